"""Validation curves of the cached runs: does a run stop improving before it stops?

`plot_curves` draws the validation minFDE (best of K, metres) of every cached run against its
epoch, one panel per folder of runs (an ETH/UCY scene, the generated world), one colour per
variant, a thin line per seed and a marker at the epoch the run kept. The minFDE axis is
logarithmic, so that the last epochs, where the runs flatten, are not squeezed under the first
ones (the generated world's first epochs are four times its last). The runs record their
curve from the converged study on (`val_curve`); runs cached without one are left out.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch

from .figures import log_metres, pyplot, save_figure
from .run_cache import run_file

__all__ = ["plot_curves", "validation_curves"]


def validation_curves(
    panels: Mapping[str, Path], variants: tuple[str, ...], seeds: list[int]
) -> dict[tuple[str, str, int], tuple[list[float], int]]:
    """``(panel, variant, seed)`` → (validation minFDE per epoch, the kept epoch) of every run
    cached as ``FOLDER/VARIANT-sSEED.pt`` (``panels``: title → folder) that recorded its
    curve."""
    curves = {}
    for panel, folder in panels.items():
        for variant in variants:
            for seed in seeds:
                path = folder / run_file(variant, seed)
                if not path.exists():
                    continue
                result = torch.load(path, weights_only=False)
                if "val_curve" in result:
                    curves[panel, variant, seed] = (list(result["val_curve"]), int(result["epoch"]))
    return curves


def plot_curves(
    panels: Mapping[str, Path],
    path: Path,
    variants: tuple[str, ...] = ("0", "F"),
    seeds: list[int] | None = None,
) -> Path | None:
    """The figure (see the module docstring) at ``path``, a panel per title of ``panels``
    (title → folder of runs) with a curve; ``None`` when no run has one."""
    curves = validation_curves(panels, variants, list(range(10)) if seeds is None else seeds)
    if not curves:
        return None
    plt = pyplot()

    shown = [panel for panel in panels if any(key[0] == panel for key in curves)]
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
        log_metres(axis)
        axis.set_xlabel("epoch (one pass)")
        axis.grid(alpha=0.3)
    axes[0][0].set_ylabel("validation minFDE (m)")
    axes[0][0].legend(fontsize=8)
    return save_figure(figure, path)
