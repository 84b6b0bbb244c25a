"""Does the world's patience stop its runs too early? The every-pass check.

``python -m examples.sail synthetic-study --converged --patience 48 --variants F --seeds 1
--out results/synthetic_converged_every_pass`` trains a run through every pass of the cap,
keeping its best validation epoch as always. Training does not depend on the stopping rule,
so that run's curve also says where the study's own rule (`SyntheticBudget.converged`: at
least 5 passes, patience 6) would have stopped it and which epoch it would have kept
(`stopping.stopping_point`). The rule, fixed before the run landed and read on validation
alone: if the every-pass run keeps an epoch past that stop with a validation minFDE at least
`MARGIN` below the one the study's rule keeps, the patience stops the world's runs too early,
and every world run is trained again with a longer one.

``python -m examples.sail study ... --synthetic-every-pass DIR`` writes
``study_every_pass.md`` (the check per run and the test errors against variant 0 of the same
seed in the converged cache, as the headline's), ``study_every_pass.csv`` and
``study_every_pass.png`` (the curves, the study rule's stop marked).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import torch

from .figures import pyplot, save_figure
from .stopping import StoppingPoint, stopping_point
from .study import (
    COLUMNS,
    VARIANTS,
    headline_markdown,
    study_rows,
    synthetic_errors,
    synthetic_subsets,
    write_csv,
)
from .synthetic import SyntheticBudget

__all__ = [
    "EVERY_PASS",
    "MARGIN",
    "PatienceCheck",
    "every_pass_markdown",
    "every_pass_rows",
    "patience_check",
    "patience_checks",
    "plot_every_pass",
    "write_every_pass",
]

MARGIN = 0.10  # the rule's margin: a validation minFDE at least 10 % lower
EVERY_PASS = "every_pass"  # the rows' budget
COMPARED = VARIANTS[1:]  # the every-pass runs; variant 0 comes from the converged cache


class PatienceCheck(NamedTuple):
    """The check of one every-pass run: what the study's rule does on its curve, what the run
    kept, the relative change of the kept validation minFDE and the rule's verdict."""

    study_rule: StoppingPoint
    every_pass: StoppingPoint
    change: float
    too_early: bool


def patience_check(
    result: dict[str, Any], *, min_epochs: int, patience: int, margin: float = MARGIN
) -> PatienceCheck:
    """The check (see the module docstring) of a run's ``result`` (``val_curve``, ``epoch``,
    ``trained_epochs``, ``val_fde``) against the rule ``min_epochs``, ``patience``."""
    if not 0.0 < margin < 1.0:
        raise ValueError(f"margin must lie in (0, 1), got {margin}")
    study_rule = stopping_point(list(result["val_curve"]), min_epochs=min_epochs, patience=patience)
    every_pass = StoppingPoint(
        int(result["trained_epochs"]), int(result["epoch"]), float(result["val_fde"])
    )
    change = every_pass.val_fde / study_rule.val_fde - 1.0
    lower = every_pass.val_fde <= (1.0 - margin) * study_rule.val_fde
    too_early = every_pass.epoch > study_rule.trained_epochs and lower
    return PatienceCheck(study_rule, every_pass, change, too_early)


def patience_checks(
    every_pass: Path, seeds: list[int], budget: SyntheticBudget | None = None
) -> dict[tuple[str, int], PatienceCheck]:
    """``(variant, seed)`` → the check of every run cached in ``every_pass``, against the rule
    of ``budget`` (`SyntheticBudget.converged` unless told)."""
    rule = SyntheticBudget.converged() if budget is None else budget
    if rule.patience is None:
        raise ValueError("the study's budget has no patience to check")
    checks = {}
    for variant in COMPARED:
        for seed in seeds:
            path = every_pass / f"{variant}-s{seed}.pt"
            if path.exists():
                result = torch.load(path, weights_only=False)
                checks[variant, seed] = patience_check(
                    result, min_epochs=rule.min_epochs, patience=rule.patience
                )
    return checks


def every_pass_rows(
    every_pass: Path, converged: Path, heldout_seed: int, seeds: list[int], *, resamples: int = 2000
) -> list[dict[str, object]]:
    """The rows (`study.COLUMNS`, budget `EVERY_PASS`) of the every-pass runs against variant
    0 of the same seeds in the converged cache ``converged``, under its rankings."""
    if not (converged / "baselines.pt").exists():
        return []
    errors = synthetic_errors(converged, heldout_seed, seeds, ("0",))
    errors |= synthetic_errors(every_pass, heldout_seed, seeds, COMPARED)
    subsets = synthetic_subsets(converged, heldout_seed)
    return study_rows("synthetic", errors, subsets, budget=EVERY_PASS, resamples=resamples)


def every_pass_markdown(
    checks: dict[tuple[str, int], PatienceCheck],
    rows: list[dict[str, object]],
    budget: SyntheticBudget | None = None,
) -> str:
    """The check per run as a table, the verdict, and the test errors against variant 0
    (`study.headline_markdown` of ``rows``) with ``study_every_pass.png`` below."""
    if not checks:
        return "No every-pass run is cached yet.\n"
    rule = SyntheticBudget.converged() if budget is None else budget
    name = f"Patience {rule.patience}"
    lines = [
        f"| Run | Passes | {name}: stops after | {name}: keeps (validation minFDE) "
        "| Every pass: keeps (validation minFDE) | Change | Too early |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (variant, seed), check in checks.items():
        study_rule, every = check.study_rule, check.every_pass
        lines.append(
            f"| `{variant}` of seed {seed} | {every.trained_epochs} | {study_rule.trained_epochs} "
            f"| {study_rule.epoch} ({study_rule.val_fde:.3f} m) "
            f"| {every.epoch} ({every.val_fde:.3f} m) | {100 * check.change:+.1f} % "
            f"| {'yes' if check.too_early else 'no'} |"
        )
    early = [key for key, check in checks.items() if check.too_early]
    verdict = (
        f"**a patience of {rule.patience} stops the world's runs too early**"
        if early
        else f"a patience of {rule.patience} does not stop the world's runs too early"
    )
    lines += [
        "",
        f"By the rule fixed before the runs landed (an epoch kept past the stop, with a "
        f"validation minFDE at least {100 * MARGIN:.0f} % lower): {verdict}.",
        "",
        headline_markdown(rows) if rows else "",
        "![Validation curves of the every-pass runs](study_every_pass.png)",
    ]
    return "\n".join(lines) + "\n"


def plot_every_pass(
    every_pass: Path,
    converged: Path,
    checks: dict[tuple[str, int], PatienceCheck],
    path: Path,
) -> Path:
    """One panel per checked run: its validation curve, the same variant and seed's curve at
    the study's rule and variant 0's (the converged cache), a dotted line where the study's
    rule stops the every-pass curve and a marker at each kept epoch."""
    plt = pyplot()

    figure, axes = plt.subplots(1, len(checks), figsize=(4.2 * len(checks), 3.2), squeeze=False)
    for axis, ((variant, seed), check) in zip(axes[0], checks.items(), strict=True):
        runs = {
            f"{variant}, every pass": every_pass / f"{variant}-s{seed}.pt",
            f"{variant}, the study's patience": converged / f"{variant}-s{seed}.pt",
            "0, the study's patience": converged / f"0-s{seed}.pt",
        }
        for label, run in runs.items():
            if not run.exists():
                continue
            result = torch.load(run, weights_only=False)
            curve, kept = list(result["val_curve"]), int(result["epoch"])
            (line,) = axis.plot(range(1, len(curve) + 1), curve, linewidth=0.9, label=label)
            axis.plot([kept], [curve[kept - 1]], "o", color=line.get_color(), markersize=3)
        axis.axvline(check.study_rule.trained_epochs, color="grey", linewidth=0.8, linestyle=":")
        axis.set_yscale("log")
        axis.set_title(f"generated world, seed {seed}", fontsize=10)
        axis.set_xlabel("epoch (one pass); dotted: the study's rule stops")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    axes[0][0].set_ylabel("validation minFDE (m)")
    return save_figure(figure, path)


def write_every_pass(
    every_pass: Path, converged: Path, heldout_seed: int, seeds: list[int], folder: Path
) -> list[Path]:
    """``study_every_pass.md``, ``study_every_pass.csv`` and, once a run is cached,
    ``study_every_pass.png`` in ``folder``."""
    checks = patience_checks(every_pass, seeds)
    rows = every_pass_rows(every_pass, converged, heldout_seed, seeds)
    folder.mkdir(parents=True, exist_ok=True)
    text, table = folder / "study_every_pass.md", folder / "study_every_pass.csv"
    text.write_text(every_pass_markdown(checks, rows))
    write_csv(rows, table, COLUMNS)
    if not checks:
        return [text, table]
    figure = plot_every_pass(every_pass, converged, checks, folder / "study_every_pass.png")
    return [text, table, figure]
