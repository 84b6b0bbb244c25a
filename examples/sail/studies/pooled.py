"""Pooled ETH/UCY tails: the test windows of every scene in one set, with paired intervals.

Leave-one-out gives five test splits, each predicted by its own scene's model. The per-scene
tails are small (ETH's Top 1 % is 4 windows), so the pooled set, the windows of all five scenes
in `eth_ucy.SCENES` order, is what can resolve a change on the Top 1 %. A ranking fixes the
subsets for every model: ``cv``, constant velocity's FDE, or ``plain_heldout``, the FDE of
variant 0 trained with a seed that is not among the compared ones (ranking by a compared
model's own errors favours that model). Changes against variant 0 of the same seed come with
`intervals.paired_change` intervals.

Reads the cache of `eth_ucy_benchmark` (``OUT/SCENE/VARIANT-sSEED.pt`` and
``OUT/SCENE/baselines.pt``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from longtail_contrast.attributes import tail_subsets

from .intervals import Change, paired_change
from .run_cache import run_file

__all__ = [
    "pooled_changes",
    "pooled_errors",
    "pooled_markdown",
    "pooled_metrics",
    "pooled_rankings",
]

PERCENTS = (1, 2, 3, 4, 5)


def pooled_errors(
    out: Path,
    scenes: list[str],
    variant: str,
    seed: int,
    split: str = "test",
    metric: str = "fde",
) -> Tensor | None:
    """``(W,)`` per-window ``metric`` (``"fde"`` or ``"ade"``: minFDE or minADE, best of K)
    of one variant and seed on ``split`` (``"test"`` or ``"val"``, each scene's fixed
    validation subset) over ``scenes``, concatenated in their order; ``None`` unless every
    scene has the run (with its validation errors, for ``"val"``)."""
    pooled = pooled_metrics(out, scenes, variant, seed, (metric,), split)
    return None if pooled is None else pooled[metric]


def pooled_metrics(
    out: Path,
    scenes: list[str],
    variant: str,
    seed: int,
    metrics: tuple[str, ...],
    split: str = "test",
) -> dict[str, Tensor] | None:
    """`pooled_errors` of several metrics at once, each scene's file read once."""
    parts: dict[str, list[Tensor]] = {metric: [] for metric in metrics}
    for scene in scenes:
        path = out / scene / run_file(variant, seed)
        if not path.exists():
            return None
        result = torch.load(path, weights_only=False)
        if split == "val" and "val" not in result:
            return None
        errors = result if split == "test" else result["val"]
        for metric in metrics:
            parts[metric].append(errors[metric])
    return {metric: torch.cat(values) for metric, values in parts.items()}


def pooled_rankings(out: Path, scenes: list[str], heldout_seed: int | None) -> dict[str, Tensor]:
    """The rankings of the pooled windows: ``cv`` always (every scene needs its baselines),
    ``plain_heldout`` where variant 0 of ``heldout_seed`` has every scene."""
    rankings = {
        "cv": torch.cat(
            [torch.load(out / s / "baselines.pt", weights_only=False)["cv1"][1] for s in scenes]
        )
    }
    if heldout_seed is not None:
        plain = pooled_errors(out, scenes, "0", heldout_seed)
        if plain is not None:
            rankings["plain_heldout"] = plain
    return rankings


def pooled_changes(
    out: Path,
    scenes: list[str],
    variant: str,
    seeds: list[int],
    rankings: dict[str, Tensor],
    *,
    resamples: int = 2000,
    split: str = "test",
) -> dict[str, dict[str, tuple[int, int, Change]]]:
    """Ranking → subset → ``(seeds, windows, change)`` of ``variant`` against variant 0 on
    the pooled windows of ``split``, over the ``seeds`` where both have every scene (empty
    without one)."""
    ours, plain = {}, {}
    for seed in seeds:
        a = pooled_errors(out, scenes, variant, seed, split)
        b = pooled_errors(out, scenes, "0", seed, split)
        if a is not None and b is not None:
            ours[seed], plain[seed] = a, b
    if not ours:
        return {}
    table: dict[str, dict[str, tuple[int, int, Change]]] = {}
    for name, rank_by in rankings.items():
        table[name] = {
            subset: (
                len(ours),
                int(mask.sum()),
                paired_change(ours, plain, mask, resamples=resamples),
            )
            for subset, mask in tail_subsets(rank_by, PERCENTS).items()
        }
    return table


def pooled_markdown(changes: dict[str, dict[str, dict[str, tuple[int, int, Change]]]]) -> str:
    """Variant → `pooled_changes` as a Markdown table: one row per variant and ranking,
    cells ``change % [low, high]``."""
    rows = [(v, r, subsets) for v, table in changes.items() for r, subsets in table.items()]
    if not rows:
        return "No variant has variant 0 of the same seed on every scene yet.\n"
    subsets = list(rows[0][2])
    sizes = ", ".join(f"{s} {rows[0][2][s][1]}" for s in subsets)
    lines = [
        "minFDE change against variant 0 of the same seed on the pooled test windows of the "
        "five scenes (%; negative is better), mean over seeds, with its 95 % paired bootstrap "
        f"interval (seeds and windows resampled). Windows per subset: {sizes}."
        + (
            " With one seed the interval holds the windows' sampling only, not the spread "
            "between seeds."
            if any(next(iter(table.values()))[0] == 1 for _, _, table in rows)
            else ""
        ),
        "",
        "| Variant | Ranking | Seeds | " + " | ".join(subsets) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in subsets) + " |",
    ]
    for variant, ranking, table in rows:
        cells = [f"{c.percent:+.1f} [{c.low:+.1f}, {c.high:+.1f}]" for _, _, c in table.values()]
        seeds = next(iter(table.values()))[0]
        lines.append(f"| {variant} | `{ranking}` | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
