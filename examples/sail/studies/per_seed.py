r"""Seed by seed: is `F` better than `0` on every seed, or only on their mean?

The headline's change is the mean over seeds of each seed's change of the mean error,
$\Delta = \frac{1}{S} \sum_s \Delta_s$ (`intervals`). This table shows every $\Delta_s$ of the
converged budget, on the number the run was kept on (its validation minFDE on All) and on the
test windows (All and the Top 1 % by constant velocity's FDE), so that a reader sees whether
the seeds agree in sign and how far apart they are next to the change itself. Its last row is
$\Delta$, the headline's figure for the test columns.

ETH/UCY's figures are over the pooled windows of the five scenes (`pooled`), validation and
test alike; the generated world's validation figure is the mean minFDE on its validation world
at the kept epoch (``val_fde`` of a run).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from longtail_contrast.attributes import tail_subsets

from .intervals import percent_change
from .pooled import pooled_errors, pooled_rankings
from .run_cache import run_file

__all__ = ["COLUMNS", "Means", "eth_ucy_means", "seed_markdown", "world_means"]

COLUMNS = ("Validation All", "Test All", "Test Top 1% by cv")
Means = dict[str, dict[int, dict[str, float]]]  # variant → seed → column of COLUMNS → minFDE (m)


def _test_means(fde: Tensor, top: Tensor) -> dict[str, float]:
    """The test columns of one run: mean minFDE on All and on the ``(W,)`` mask ``top``."""
    fde = fde.double()
    return {"Test All": float(fde.mean()), "Test Top 1% by cv": float(fde[top].mean())}


def eth_ucy_means(
    out: Path, scenes: list[str], seeds: list[int], variants: tuple[str, ...] = ("0", "F")
) -> Means:
    """`Means` of the ETH/UCY cache ``out`` over the pooled windows of ``scenes``: every run
    of ``variants`` and ``seeds`` with its test and validation errors on every scene."""
    if not all((out / scene / "baselines.pt").exists() for scene in scenes):
        return {}
    top = tail_subsets(pooled_rankings(out, scenes, None)["cv"], (1,))["Top 1%"]
    means: Means = {}
    for variant in variants:
        for seed in seeds:
            test = pooled_errors(out, scenes, variant, seed)
            val = pooled_errors(out, scenes, variant, seed, "val")
            if test is not None and val is not None:
                row = {"Validation All": float(val.double().mean())} | _test_means(test, top)
                means.setdefault(variant, {})[seed] = row
    return means


def world_means(out: Path, seeds: list[int], variants: tuple[str, ...] = ("0", "F")) -> Means:
    """`Means` of the generated world's cache ``out``: every run of ``variants`` and
    ``seeds`` (its kept validation minFDE and its test errors)."""
    if not (out / "baselines.pt").exists():
        return {}
    baselines = torch.load(out / "baselines.pt", weights_only=False)
    top = tail_subsets(baselines["cv1"][1], (1,))["Top 1%"]
    means: Means = {}
    for variant in variants:
        for seed in seeds:
            path = out / run_file(variant, seed)
            if path.exists():
                result = torch.load(path, weights_only=False)
                row = {"Validation All": float(result["val_fde"])}
                means.setdefault(variant, {})[seed] = row | _test_means(result["fde"], top)
    return means


def seed_markdown(datasets: dict[str, Means], *, variant: str = "F", reference: str = "0") -> str:
    r"""One table per dataset (title → `Means`): a row per seed that ``variant`` shares with
    ``reference``, each cell ``reference → variant (Δ_s)`` in metres and %, then the row of
    $\Delta$, the mean of the $\Delta_s$ above it."""
    parts = []
    for title, means in datasets.items():
        ours, plain = means.get(variant, {}), means.get(reference, {})
        seeds = sorted(set(ours) & set(plain))
        if not seeds:
            continue
        changes = {c: [percent_change(ours[s][c], plain[s][c]) for s in seeds] for c in COLUMNS}
        lines = [
            f"**{title}**, `{reference}` → `{variant}` of the same seed, minFDE (m) and change",
            "",
            "| Seed | " + " | ".join(COLUMNS) + " |",
            "| --- |" + " --- |" * len(COLUMNS),
        ]
        for index, seed in enumerate(seeds):
            cells = [
                f"{plain[seed][c]:.3f} → {ours[seed][c]:.3f} ({changes[c][index]:+.1f} %)"
                for c in COLUMNS
            ]
            lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        mean = [f"{sum(changes[c]) / len(seeds):+.1f} %" for c in COLUMNS]
        count = f"{len(seeds)} seed" + ("s" if len(seeds) > 1 else "")
        lines.append(f"| Mean change ({count}) | " + " | ".join(mean) + " |")
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts) if parts else "No seed has both variants yet.\n"
