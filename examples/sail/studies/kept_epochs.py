"""The epochs the validation kept: the table the converged criterion is read on.

The criterion (at most 20 % of the runs keep their last epoch) is a weak test where the
validation curve is noisy: a curve still falling can keep an epoch just before the end. So the
table also gives, from each run's validation curve, how much its best validation minFDE fell
over the last eighth of the epochs it trained (`last_eighth_change`): about 0 where the runs
have flattened, clearly below 0 where they still improve.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

import torch

from .run_cache import last_epoch_kept, run_file

__all__ = ["KeptEpochs", "last_eighth_change", "selected_epochs"]


class KeptEpochs(NamedTuple):
    """One row of `selected_epochs`: the epoch each run kept, the runs' caps, how many kept
    the last epoch they trained, and the `last_eighth_change` of each run with a curve."""

    name: str
    kept: list[int]
    caps: set[int]
    last: int
    last_eighth: list[float]


def last_eighth_change(curve: list[float]) -> float | None:
    r"""The change (%) of the best validation minFDE over the last eighth of a run's epochs.

    .. math::
        100 \left( \frac{\min_{e \le n} v_e}{\min_{e \le n - m} v_e} - 1 \right),
        \qquad m = \max\left(1, \operatorname{round}(n / 8)\right)

    Parameters
    ----------
    curve : list of float, length n
        The validation minFDE after each epoch trained (``val_curve``).

    Returns
    -------
    float or None
        At most 0; ``None`` for a curve of fewer than 2 epochs, which has no last eighth.
    """
    n = len(curve)
    if n < 2:
        return None
    m = max(1, round(n / 8))
    return 100.0 * (min(curve) / min(curve[: n - m]) - 1.0)


def selected_epochs(folders: Iterable[Path], seeds: list[int], variants: tuple[str, ...]) -> str:
    """A Markdown table of the epochs the validation kept, per variant: the runs' cap (their
    budget's epochs), how often each epoch was kept over the runs cached as
    ``FOLDER/VARIANT-sSEED.pt``, the share of runs that kept the last, and the median and
    range of `last_eighth_change` over the runs that recorded their curve; where two variants
    or more have runs, a last row ``all`` over every run, the share the converged criterion
    reads; a sentence instead of a table while no run is cached."""
    folders = list(folders)
    rows: list[KeptEpochs] = []
    for variant in variants:
        kept, caps, last, last_eighth = [], set(), 0, []
        for folder in folders:
            for seed in seeds:
                path = folder / run_file(variant, seed)
                if path.exists():
                    result = torch.load(path, weights_only=False)
                    kept.append(int(result["epoch"]))
                    caps.add(int(result["budget"]["epochs"]))
                    last += last_epoch_kept(result)
                    change = last_eighth_change(list(result.get("val_curve", [])))
                    if change is not None:
                        last_eighth.append(change)
        if kept:
            rows.append(KeptEpochs(variant, kept, caps, last, last_eighth))
    if not rows:
        return "No run is cached yet.\n"
    if len(rows) > 1:
        rows.append(
            KeptEpochs(
                "all",
                [epoch for row in rows for epoch in row.kept],
                set().union(*(row.caps for row in rows)),
                sum(row.last for row in rows),
                [change for row in rows for change in row.last_eighth],
            )
        )
    lines = [
        "| Variant | Runs | Cap | Kept epoch: runs | Kept the last epoch "
        "| Best validation over the last eighth: median (range) |",
        "| --- | --- | --- | --- | --- | --- |",
        *(_epochs_row(row) for row in rows),
    ]
    return "\n".join(lines) + "\n"


def _epochs_row(row: KeptEpochs) -> str:
    """One line of `selected_epochs`'s table."""
    counts = ", ".join(f"{e}: {row.kept.count(e)}" for e in sorted(set(row.kept)))
    cap = ", ".join(str(c) for c in sorted(row.caps))
    share = f"{100 * row.last / len(row.kept):.0f} %"
    falls = row.last_eighth
    eighth = (
        f"{statistics.median(falls):+.1f} % ({min(falls):+.1f} to {max(falls):+.1f})"
        if falls
        else "–"
    )
    return f"| {row.name} | {len(row.kept)} | {cap} | {counts} | {share} | {eighth} |"
