"""Choosing among the objective's options on the validation windows only.

Every candidate (``F`` and its option variants, see `eth_ucy_benchmark`) is compared with
variant 0 of the same seed on the pooled validation windows of the five scenes (each scene's
fixed validation subset, predicted by that scene's model), whose tails constant velocity's FDE
on them defines. All candidates are compared on the same seeds, those that every candidate with
a run has: a candidate with more seeds than the others would otherwise be judged on other
models, and its interval would be narrower for that alone. The rule mirrors the study's target:
among the candidates whose change of minFDE on All is at most ``max_all_pct``, the one with the
lowest change on ``tail``; if none qualifies, the one with the lowest change on All. The test
windows are never read.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from .intervals import Change
from .pooled import pooled_changes, pooled_errors

__all__ = ["choose", "selection_markdown", "shared_seeds", "val_changes", "val_ranking"]


def val_ranking(out: Path, scenes: list[str]) -> Tensor | None:
    """``(W,)`` constant velocity's FDE on the pooled validation windows; ``None`` unless
    every scene's ``baselines.pt`` has it."""
    parts = []
    for scene in scenes:
        path = out / scene / "baselines.pt"
        baselines = torch.load(path, weights_only=False) if path.exists() else {}
        if "val_cv1" not in baselines:
            return None
        parts.append(baselines["val_cv1"][1])
    return torch.cat(parts)


def shared_seeds(
    out: Path, scenes: list[str], candidates: list[str], seeds: list[int]
) -> list[int]:
    """The ``seeds`` on which variant 0 and every candidate that has any such run have
    validation errors on every scene (empty where no seed is shared by all of them)."""
    plain = {s for s in seeds if pooled_errors(out, scenes, "0", s, "val") is not None}
    per_candidate = [
        {s for s in plain if pooled_errors(out, scenes, variant, s, "val") is not None}
        for variant in candidates
    ]
    present = [found for found in per_candidate if found]
    return sorted(set.intersection(*present)) if present else []


def val_changes(
    out: Path, scenes: list[str], candidates: list[str], seeds: list[int], *, resamples: int = 2000
) -> dict[str, dict[str, tuple[int, int, Change]]]:
    """Candidate → subset → ``(seeds, windows, change)`` against variant 0 on the pooled
    validation windows, every candidate on the `shared_seeds` (candidates without a
    comparable run are left out; empty where no seed is shared)."""
    ranking = val_ranking(out, scenes)
    shared = shared_seeds(out, scenes, candidates, seeds)
    if ranking is None or not shared:
        return {}
    changes = {}
    for variant in candidates:
        table = pooled_changes(
            out, scenes, variant, shared, {"cv": ranking}, resamples=resamples, split="val"
        )
        if table:
            changes[variant] = table["cv"]
    return changes


def choose(
    changes: dict[str, dict[str, tuple[int, int, Change]]],
    *,
    tail: str = "Top 1%",
    max_all_pct: float = 2.0,
) -> str:
    """The chosen candidate of `val_changes` (module docstring); raises without one."""
    if not changes:
        raise ValueError("no candidate has validation errors next to variant 0 of its seed")
    allowed = [v for v, table in changes.items() if table["All"][2].percent <= max_all_pct]
    if allowed:
        return min(allowed, key=lambda v: changes[v][tail][2].percent)
    return min(changes, key=lambda v: changes[v]["All"][2].percent)


def selection_markdown(
    changes: dict[str, dict[str, tuple[int, int, Change]]], chosen: str, *, tail: str = "Top 1%"
) -> str:
    """The candidates' validation changes as a Markdown table, the chosen one in bold."""
    if not changes:
        return (
            "No seed has the validation errors of variant 0 and of every candidate with a "
            "run yet.\n"
        )
    subsets = list(next(iter(changes.values())))
    sizes = ", ".join(f"{s} {table[1]}" for s, table in next(iter(changes.values())).items())
    lines = [
        "minFDE change against variant 0 of the same seed on the pooled **validation** "
        "windows (%, negative is better; tails by constant velocity's FDE), with 95 % paired "
        "bootstrap intervals, every candidate on the seeds that all of them have. "
        f"Windows per subset: {sizes}. Chosen: the lowest {tail} change "
        "among those with All at most +2 %.",
        "",
        "| Candidate | Seeds | " + " | ".join(subsets) + " |",
        "| --- | --- | " + " | ".join("---" for _ in subsets) + " |",
    ]
    for variant, table in changes.items():
        cells = [f"{c.percent:+.1f} [{c.low:+.1f}, {c.high:+.1f}]" for _, _, c in table.values()]
        name = f"**{variant}**" if variant == chosen else variant
        seeds = next(iter(table.values()))[0]
        lines.append(f"| {name} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
