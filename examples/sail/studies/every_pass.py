"""Did the generated world's first patience stop its runs too early? The every-pass check.

The world's converged runs at a cap of 48 passes first stopped once 6 passes had not lowered
the validation minFDE (those runs are kept in ``results/synthetic_converged_patience6/``). `F`
of seed 1 was then trained through every pass of the cap, keeping its best validation epoch as
always. Training does not depend on the stopping rule, so a run trained further says, from its
own curve, where the earlier run's rule (its ``min_epochs`` and ``patience``) stops it and which
epoch that rule keeps (`stopping.stopping_point`); it does depend on the cap, whose fractions
set the warm-up, the re-clustering and the momentum, so only runs of the earlier runs' cap are
checked. The rule of the check, fixed before the run landed and read on validation alone: if
the longer run keeps an epoch past that stop with a validation minFDE at least `MARGIN` below
the one the earlier rule keeps, the earlier rule stopped the run too early, and every world run
is trained again with a longer patience.

``python -m examples.sail study ... --synthetic-earlier-cap RUNS --synthetic-superseded DIR``
writes ``study_every_pass.md`` (the check of every run in ``RUNS``, the world's runs through
every pass of the cap of 48, against the rule of ``DIR``'s runs) and ``study_every_pass.png``
(their curves, beside ``DIR``'s run of the same variant and seed where there is one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import torch

from .figures import log_metres, pyplot, save_figure
from .run_cache import run_file, shared_budget
from .stopping import StoppingPoint, stopping_point
from .study import VARIANTS

__all__ = [
    "MARGIN",
    "PatienceCheck",
    "every_pass_markdown",
    "patience_check",
    "patience_checks",
    "plot_every_pass",
    "superseded_rule",
    "write_every_pass",
]

MARGIN = 0.10  # the rule's margin: a validation minFDE at least 10 % lower


class PatienceCheck(NamedTuple):
    """The check of one longer run: the earlier rule (``patience``) and what it does on the
    run's curve, what the run kept and the verdict; `change` is the relative change of the
    kept validation minFDE."""

    patience: int
    earlier_rule: StoppingPoint
    longer_run: StoppingPoint
    too_early: bool

    @property
    def change(self) -> float:
        """The relative change of the kept validation minFDE, the longer run's against the
        earlier rule's."""
        return self.longer_run.val_fde / self.earlier_rule.val_fde - 1.0


def patience_check(
    result: dict[str, Any], *, min_epochs: int, patience: int, margin: float = MARGIN
) -> PatienceCheck:
    """The check (see the module docstring) of a longer run's ``result`` (``val_curve``,
    ``epoch``, ``trained_epochs``, ``val_fde``) against the earlier rule ``min_epochs``,
    ``patience``."""
    if not 0.0 < margin < 1.0:
        raise ValueError(f"margin must lie in (0, 1), got {margin}")
    earlier = stopping_point(list(result["val_curve"]), min_epochs=min_epochs, patience=patience)
    longer = StoppingPoint(
        int(result["trained_epochs"]), int(result["epoch"]), float(result["val_fde"])
    )
    lower = longer.val_fde <= (1.0 - margin) * earlier.val_fde
    too_early = longer.epoch > earlier.trained_epochs and lower
    return PatienceCheck(patience, earlier, longer, too_early)


def superseded_rule(superseded: Path) -> dict[str, int]:
    """The budget's cap (``epochs``) and stopping rule (``min_epochs``, ``patience``) of the
    runs cached in ``superseded``, which they all share."""
    epochs, min_epochs, patience = shared_budget(
        superseded, ("epochs", "min_epochs", "patience"), concept="stopping rule"
    )
    return {"epochs": epochs, "min_epochs": min_epochs, "patience": patience}


def patience_checks(
    longer: Path, superseded: Path, seeds: list[int]
) -> dict[tuple[str, int], PatienceCheck]:
    """``(variant, seed)`` → the check of every run of the cache ``longer`` against the rule
    of the runs in ``superseded`` (`superseded_rule`), which must share their cap."""
    rule = superseded_rule(superseded)
    cap = rule.pop("epochs")
    checks = {}
    for variant in VARIANTS:
        for seed in seeds:
            path = longer / run_file(variant, seed)
            if path.exists():
                result = torch.load(path, weights_only=False)
                if result["budget"].get("epochs") != cap:
                    raise ValueError(
                        f"{path} has a cap of {result['budget'].get('epochs')} epochs and the "
                        f"runs in {superseded} one of {cap}: a rule is checked on runs of its "
                        "own cap, whose fractions set the schedule"
                    )
                checks[variant, seed] = patience_check(result, **rule)
    return checks


def every_pass_markdown(checks: dict[tuple[str, int], PatienceCheck]) -> str:
    """The check per run as a table, with ``study_every_pass.png`` below."""
    if not checks:
        return "No run through every pass of the cap is cached yet.\n"
    lines = [
        "| Run | Passes | Earlier rule: stops after | keeps (validation minFDE) "
        "| Every pass: keeps (validation minFDE) | Change | Stopped too early |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (variant, seed), check in checks.items():
        earlier, longer = check.earlier_rule, check.longer_run
        lines.append(
            f"| `{variant}` of seed {seed} | {longer.trained_epochs} "
            f"| {earlier.trained_epochs} (patience {check.patience}) "
            f"| {earlier.epoch} ({earlier.val_fde:.3f} m) "
            f"| {longer.epoch} ({longer.val_fde:.3f} m) | {100 * check.change:+.1f} % "
            f"| {'**yes**' if check.too_early else 'no'} |"
        )
    early = sum(check.too_early for check in checks.values())
    lines += [
        "",
        f"Stopped too early (an epoch kept past the earlier rule's stop, with a validation "
        f"minFDE at least {100 * MARGIN:.0f} % lower): {early} of {len(checks)} runs.",
        "",
        "![Validation curves of the runs through every pass of the cap](study_every_pass.png)",
    ]
    return "\n".join(lines) + "\n"


def plot_every_pass(
    longer: Path,
    superseded: Path,
    checks: dict[tuple[str, int], PatienceCheck],
    path: Path,
) -> Path:
    """One panel per checked run: its validation curve, the superseded run's (dashed, so that
    where it is the same curve both show) and, for a variant other than 0, variant 0's of the
    same seed; each role in one colour in every panel, a dotted line where the earlier rule
    stops the longer curve and a marker at each kept epoch."""
    plt = pyplot()

    columns = min(4, len(checks))
    rows = -(-len(checks) // columns)
    figure, axes = plt.subplots(
        rows, columns, figsize=(4.2 * columns, 3.2 * rows), squeeze=False, sharey=True
    )
    for axis in axes.flat[len(checks) :]:
        axis.set_visible(False)
    for axis, ((variant, seed), check) in zip(axes.flat, checks.items(), strict=False):
        name = run_file(variant, seed)
        runs = [  # label, cached run, colour, line style
            (f"{variant}, every pass", longer / name, "C0", "-"),
            (f"{variant}, patience {check.patience}", superseded / name, "C1", "--"),
        ]
        if variant != "0":
            runs.append(("0, every pass", longer / run_file("0", seed), "C2", "-"))
        for label, run, colour, style in runs:
            if not run.exists():
                continue
            result = torch.load(run, weights_only=False)
            curve, kept = list(result["val_curve"]), int(result["epoch"])
            epochs = range(1, len(curve) + 1)
            axis.plot(epochs, curve, style, color=colour, linewidth=0.9, label=label)
            axis.plot([kept], [curve[kept - 1]], "o", color=colour, markersize=3)
        axis.axvline(check.earlier_rule.trained_epochs, color="grey", linewidth=0.8, linestyle=":")
        log_metres(axis)
        axis.set_title(f"generated world, {variant} of seed {seed}", fontsize=10)
        axis.set_xlabel("epoch (one pass); dotted: the earlier rule stops")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    for axis in axes[:, 0]:
        axis.set_ylabel("validation minFDE (m)")
    return save_figure(figure, path)


def write_every_pass(longer: Path, superseded: Path, seeds: list[int], folder: Path) -> list[Path]:
    """``study_every_pass.md`` and, once a run is checked, ``study_every_pass.png`` in
    ``folder``."""
    checks = patience_checks(longer, superseded, seeds)
    folder.mkdir(parents=True, exist_ok=True)
    text = folder / "study_every_pass.md"
    text.write_text(every_pass_markdown(checks))
    if not checks:
        return [text]
    return [text, plot_every_pass(longer, superseded, checks, folder / "study_every_pass.png")]
