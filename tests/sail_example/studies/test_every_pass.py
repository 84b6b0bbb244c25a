"""The every-pass check: where the earlier rule stops a longer run's curve, and the verdict."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from examples.sail.studies.every_pass import (
    every_pass_markdown,
    patience_check,
    patience_checks,
    write_every_pass,
)
from examples.sail.studies.run_cache import save_result


def run_of(curve: list[float], patience: int = 48, cap: int = 48) -> dict[str, object]:
    """A finished run of a budget of ``cap`` epochs that trained every epoch of ``curve``, its
    best epoch kept."""
    kept = min(range(len(curve)), key=lambda i: curve[i]) + 1
    return {
        "val_curve": curve,
        "epoch": kept,
        "trained_epochs": len(curve),
        "val_fde": curve[kept - 1],
        "budget": {"epochs": cap, "min_epochs": 5, "patience": patience},
    }


# the earlier rule (5 epochs at least, patience 2) stops this prefix after epoch 6, keeping
# epoch 4 (0.60)
PREFIX = [1.0, 0.8, 0.7, 0.6, 0.65, 0.62]


@pytest.mark.parametrize(
    ("tail", "kept", "change", "too_early"),
    [
        ([0.64, 0.50, 0.55], 8, 0.50 / 0.60 - 1, True),  # 16.7 % lower, past the stop
        ([0.64, 0.55, 0.58], 8, 0.55 / 0.60 - 1, False),  # 8.3 % lower: within the margin
        ([0.64, 0.61, 0.63], 4, 0.0, False),  # the longer run keeps the same epoch
        ([0.64, 0.9 * 0.60], 8, -0.10, True),  # exactly 10 % lower counts
    ],
)
def test_the_check_says_too_early_only_past_the_stop_and_the_margin(
    tail: list[float], kept: int, change: float, too_early: bool
) -> None:
    check = patience_check(run_of([*PREFIX, *tail]), min_epochs=5, patience=2)
    assert (check.earlier_rule.trained_epochs, check.earlier_rule.epoch) == (6, 4)
    assert check.earlier_rule.val_fde == 0.60 and check.longer_run.epoch == kept
    assert math.isclose(check.change, change, abs_tol=1e-12)
    assert check.too_early is too_early and check.patience == 2


def test_a_margin_outside_zero_and_one_is_refused() -> None:
    with pytest.raises(ValueError, match="margin"):
        patience_check(run_of(PREFIX), min_epochs=5, patience=2, margin=1.5)


def caches(tmp_path: Path, longer: dict[str, list[float]]) -> tuple[Path, Path]:
    """A converged cache of runs of seed 1 (variant → curve, every pass) and a superseded
    one, where patience 2 stopped each variant's run on the first 6 epochs of its curve."""
    converged, superseded = tmp_path / "converged", tmp_path / "superseded"
    for variant, curve in longer.items():
        save_result(run_of(curve), converged / f"{variant}-s1.pt")
        save_result(run_of(curve[:6], patience=2), superseded / f"{variant}-s1.pt")
    return converged, superseded


def test_each_run_is_checked_against_the_superseded_rule(tmp_path: Path) -> None:
    converged, superseded = caches(
        tmp_path,
        {"F": [*PREFIX, 0.64, 0.50], "0": PREFIX},  # 0 ends where patience 2 ends it
    )
    checks = patience_checks(converged, superseded, [0, 1])
    assert list(checks) == [("0", 1), ("F", 1)]
    assert checks["F", 1].too_early and not checks["0", 1].too_early
    text = every_pass_markdown(checks)
    row = "| `F` of seed 1 | 8 | 6 (patience 2) | 4 (0.600 m) | 8 (0.500 m) | -16.7 % | **yes** |"
    assert row in text and "1 of 2 runs" in text
    assert (
        "| `0` of seed 1 | 6 | 6 (patience 2) | 4 (0.600 m) | 4 (0.600 m) | +0.0 % | no |" in text
    )
    written = write_every_pass(converged, superseded, [1], tmp_path / "docs")
    assert [p.name for p in written] == ["study_every_pass.md", "study_every_pass.png"]
    assert written[1].stat().st_size > 0


def test_a_run_without_a_superseded_one_is_checked_by_the_rule_alone(tmp_path: Path) -> None:
    converged, superseded = caches(tmp_path, {"F": [*PREFIX, 0.64, 0.61, 0.63]})
    save_result(run_of([*PREFIX, 0.5]), converged / "F-s2.pt")  # seed 2 has no superseded run
    text = every_pass_markdown(patience_checks(converged, superseded, [1, 2]))
    assert (
        "| `F` of seed 1 | 9 | 6 (patience 2) | 4 (0.600 m) | 4 (0.600 m) | +0.0 % | no |" in text
    )
    assert "| `F` of seed 2 | 7 | 6 (patience 2) | 4 (0.600 m) | 7 (0.500 m) |" in text
    assert "1 of 2 runs" in text


def test_without_a_run_of_the_current_rule_the_page_says_so(tmp_path: Path) -> None:
    _, superseded = caches(tmp_path, {"0": PREFIX})
    written = write_every_pass(tmp_path / "empty", superseded, [1], tmp_path)
    assert [p.name for p in written] == ["study_every_pass.md"]
    assert written[0].read_text() == "No run through every pass of the cap is cached yet.\n"


def test_superseded_runs_of_two_rules_are_refused(tmp_path: Path) -> None:
    converged, superseded = caches(tmp_path, {"0": PREFIX})
    save_result(run_of(PREFIX, patience=3), superseded / "F-s1.pt")
    with pytest.raises(ValueError, match="one stopping rule"):
        patience_checks(converged, superseded, [1])
    with pytest.raises(ValueError, match="one stopping rule"):
        patience_checks(converged, tmp_path / "nothing", [1])


def test_a_run_of_another_cap_is_not_checked_against_the_rule(tmp_path: Path) -> None:
    """The cap sets the schedule (warm-up, re-clustering, momentum), so a run of a longer cap
    is not the earlier run trained further."""
    converged, superseded = caches(tmp_path, {"0": PREFIX})
    save_result(run_of([*PREFIX, 0.5], cap=96), converged / "F-s1.pt")
    with pytest.raises(ValueError, match=r"a cap of 96 epochs and the runs in .* one of 48"):
        patience_checks(converged, superseded, [1])
