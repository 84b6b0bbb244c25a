"""Validation curves of the cached runs: does a run stop improving before it stops?

`plot_curves` draws the validation minFDE (best of 20, metres) of every cached run against its
epoch, one panel per scene, one colour per variant, a thin line per seed and a marker at the
epoch the run kept. The runs record their curve from the converged study on (`val_curve`);
runs cached without one are left out.
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["plot_curves", "validation_curves"]


def validation_curves(
    out: Path, scenes: list[str], variants: tuple[str, ...], seeds: list[int]
) -> dict[tuple[str, str, int], tuple[list[float], int]]:
    """``(scene, variant, seed)`` → (validation minFDE per epoch, the kept epoch) of every
    cached run that recorded its curve."""
    curves = {}
    for scene in scenes:
        for variant in variants:
            for seed in seeds:
                path = out / scene / f"{variant}-s{seed}.pt"
                if not path.exists():
                    continue
                result = torch.load(path, weights_only=False)
                if "val_curve" in result:
                    curves[scene, variant, seed] = (list(result["val_curve"]), int(result["epoch"]))
    return curves


def plot_curves(
    out: Path,
    path: Path,
    scenes: list[str],
    variants: tuple[str, ...] = ("0", "F"),
    seeds: list[int] | None = None,
) -> Path | None:
    """The figure (see the module docstring) at ``path``; ``None`` when no run has a curve."""
    curves = validation_curves(out, scenes, variants, list(range(10)) if seeds is None else seeds)
    if not curves:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [scene for scene in scenes if any(key[0] == scene for key in curves)]
    figure, axes = plt.subplots(1, len(shown), figsize=(3.6 * len(shown), 3.2), squeeze=False)
    colours = dict(zip(variants, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for axis, scene in zip(axes[0], shown, strict=True):
        for (where, variant, seed), (curve, kept) in curves.items():
            if where != scene:
                continue
            epochs = range(1, len(curve) + 1)
            label = (
                variant
                if seed == min(s for w, v, s in curves if (w, v) == (scene, variant))
                else None
            )
            axis.plot(epochs, curve, color=colours[variant], linewidth=0.9, alpha=0.8, label=label)
            axis.plot([kept], [curve[kept - 1]], "o", color=colours[variant], markersize=3)
        axis.set_title(scene)
        axis.set_xlabel("epoch (one pass)")
        axis.grid(alpha=0.3)
    axes[0][0].set_ylabel("validation minFDE (m)")
    axes[0][0].legend(fontsize=8)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
