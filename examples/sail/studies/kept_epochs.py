"""The epochs the validation kept: the table the converged criterion is read on."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import torch

from .run_cache import last_epoch_kept, run_file

__all__ = ["selected_epochs"]


def selected_epochs(folders: Iterable[Path], seeds: list[int], variants: tuple[str, ...]) -> str:
    """A Markdown table of the epochs the validation kept, per variant: the runs' cap (their
    budget's epochs), how often each epoch was kept over the runs cached as
    ``FOLDER/VARIANT-sSEED.pt``, and the share of runs that kept the last; where two variants
    or more have runs, a last row ``all`` over every run, the share the converged criterion
    reads; a sentence instead of a table while no run is cached."""
    folders = list(folders)
    rows: list[tuple[str, list[int], set[int], int]] = []
    for variant in variants:
        kept, caps, last = [], set(), 0
        for folder in folders:
            for seed in seeds:
                path = folder / run_file(variant, seed)
                if path.exists():
                    result = torch.load(path, weights_only=False)
                    kept.append(int(result["epoch"]))
                    caps.add(int(result["budget"]["epochs"]))
                    last += last_epoch_kept(result)
        if kept:
            rows.append((variant, kept, caps, last))
    if not rows:
        return "No run is cached yet.\n"
    if len(rows) > 1:
        every_kept = [epoch for _, kept, _, _ in rows for epoch in kept]
        every_cap = set().union(*(caps for _, _, caps, _ in rows))
        rows.append(("all", every_kept, every_cap, sum(last for *_, last in rows)))
    lines = [
        "| Variant | Runs | Cap | Kept epoch: runs | Kept the last epoch |",
        "| --- | --- | --- | --- | --- |",
        *(_epochs_row(*row) for row in rows),
    ]
    return "\n".join(lines) + "\n"


def _epochs_row(name: str, kept: list[int], caps: set[int], last: int) -> str:
    """One row of `selected_epochs`: ``kept`` the epochs its runs kept, ``last`` how many of
    them kept the last epoch of their cap."""
    counts = ", ".join(f"{e}: {kept.count(e)}" for e in sorted(set(kept)))
    cap = ", ".join(str(c) for c in sorted(caps))
    share = f"{100 * last / len(kept):.0f} %"
    return f"| {name} | {len(kept)} | {cap} | {counts} | {share} |"
