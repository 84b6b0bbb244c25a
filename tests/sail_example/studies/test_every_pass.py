"""The every-pass check: where the study's rule stops a longer run's curve, and the verdict."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from test_ablation import LABELS, fake_world

from examples.sail.studies.every_pass import (
    every_pass_markdown,
    every_pass_rows,
    patience_check,
    patience_checks,
    write_every_pass,
)
from examples.sail.studies.run_cache import save_result
from examples.sail.studies.stopping import stopping_point
from examples.sail.studies.synthetic import SyntheticBudget

RESULTS = Path(__file__).resolve().parents[3] / "results"


def literal_stop(curve: list[float], min_epochs: int, patience: int | None) -> tuple[int, int]:
    """The rule written out: the first epoch t, at least 1 and ``min_epochs``, that is
    ``patience`` epochs past the first lowest value of ``curve[:t]``; else the curve's end.
    Returns (epochs trained, epoch kept)."""
    for t in range(1, len(curve) + 1):
        best = min(range(t), key=lambda i: (curve[i], i)) + 1
        if patience is not None and t >= min_epochs and t - best >= patience:
            return t, best
    return len(curve), min(range(len(curve)), key=lambda i: (curve[i], i)) + 1


@given(
    curve=st.lists(st.sampled_from([0.5, 0.6, 0.7, 0.8, 1.0]), min_size=1, max_size=30),
    min_epochs=st.integers(0, 8),
    patience=st.one_of(st.none(), st.integers(1, 8)),
)
def test_the_stopping_point_is_the_rule_written_out(
    curve: list[float], min_epochs: int, patience: int | None
) -> None:
    point = stopping_point(curve, min_epochs=min_epochs, patience=patience)
    assert (point.trained_epochs, point.epoch) == literal_stop(curve, min_epochs, patience)
    assert point.val_fde == curve[point.epoch - 1]


def test_the_stopping_point_of_a_committed_run_is_where_it_stopped() -> None:
    """On the committed runs of the converged studies, the curve replayed under each run's own
    rule ends where the run ended, keeping the epoch it kept."""
    paths = [
        p
        for folder in ("synthetic_converged", "synthetic_converged_patience3", "eth_ucy_converged")
        for p in sorted((RESULTS / folder).rglob("*-s*.pt"))
    ]
    if not paths:
        pytest.skip("no committed converged run in results/")
    for path in paths:
        result = torch.load(path, weights_only=False)
        rule = result["budget"]
        point = stopping_point(
            list(result["val_curve"]), min_epochs=rule["min_epochs"], patience=rule["patience"]
        )
        assert point.trained_epochs == result["trained_epochs"], path
        assert point.epoch == result["epoch"] and math.isclose(point.val_fde, result["val_fde"])


def test_an_empty_curve_has_no_stopping_point() -> None:
    with pytest.raises(ValueError, match="at least one epoch"):
        stopping_point([], min_epochs=0, patience=1)


def run_of(curve: list[float]) -> dict[str, object]:
    """A finished run through every pass of ``curve``: its best epoch kept."""
    kept = min(range(len(curve)), key=lambda i: curve[i]) + 1
    return {
        "val_curve": curve,
        "epoch": kept,
        "trained_epochs": len(curve),
        "val_fde": curve[kept - 1],
    }


# the study's rule (5 epochs at least, patience 2 here) stops this prefix after epoch 6,
# keeping epoch 4 (0.60)
PREFIX = [1.0, 0.8, 0.7, 0.6, 0.65, 0.62]


@pytest.mark.parametrize(
    ("tail", "kept", "change", "too_early"),
    [
        ([0.64, 0.50, 0.55], 8, 0.50 / 0.60 - 1, True),  # 16.7 % lower, past the stop
        ([0.64, 0.55, 0.58], 8, 0.55 / 0.60 - 1, False),  # 8.3 % lower: within the margin
        ([0.64, 0.61, 0.63], 4, 0.0, False),  # the every-pass run keeps the same epoch
        ([0.64, 0.9 * 0.60], 8, -0.10, True),  # exactly 10 % lower counts
    ],
)
def test_the_check_says_too_early_only_past_the_stop_and_the_margin(
    tail: list[float], kept: int, change: float, too_early: bool
) -> None:
    check = patience_check(run_of([*PREFIX, *tail]), min_epochs=5, patience=2)
    assert (check.study_rule.trained_epochs, check.study_rule.epoch) == (6, 4)
    assert check.study_rule.val_fde == 0.60 and check.every_pass.epoch == kept
    assert math.isclose(check.change, change, abs_tol=1e-12)
    assert check.too_early is too_early


def test_a_margin_outside_zero_and_one_is_refused() -> None:
    with pytest.raises(ValueError, match="margin"):
        patience_check(run_of(PREFIX), min_epochs=5, patience=2, margin=1.5)


def cached_world(tmp_path: Path, every_pass_fde: torch.Tensor, curve: list[float]) -> Path:
    """A converged cache (variant 0 and F of seed 1) and an every-pass folder beside it holding
    F of seed 1 with ``curve`` and ``every_pass_fde``; returns the every-pass folder."""
    plain = torch.linspace(0.5, 1.5, len(LABELS))
    fake_world(tmp_path / "converged", {"0": {1: plain}, "F": {1: plain}})
    for name in ("0-s1.pt", "F-s1.pt"):
        path = tmp_path / "converged" / name
        result = torch.load(path, weights_only=False) | run_of(curve[:7])
        save_result(result, path)
    every = tmp_path / "every_pass"
    result = {"ade": every_pass_fde / 2, "fde": every_pass_fde, **run_of(curve)}
    save_result(result, every / "F-s1.pt")
    return every


def test_the_every_pass_run_is_compared_with_variant_0_of_its_seed(tmp_path: Path) -> None:
    plain = torch.linspace(0.5, 1.5, len(LABELS))
    every = cached_world(tmp_path, 0.8 * plain, [*PREFIX, 0.64, 0.50])
    budget = SyntheticBudget.converged(patience=2)
    rows = every_pass_rows(every, tmp_path / "converged", 5, [0, 1], resamples=100)
    cell = {(r["variant"], r["ranking"], r["subset"]): r for r in rows}
    assert {r["budget"] for r in rows} == {"every_pass"}
    for subset in ("hard_brake", "near_miss", "All"):
        assert math.isclose(cell["F", "world", subset]["change_pct"], -20.0, abs_tol=1e-3)
    checks = patience_checks(every, [0, 1], budget)
    assert list(checks) == [("F", 1)] and checks["F", 1].too_early
    text = every_pass_markdown(checks, rows, budget)
    assert "| `F` of seed 1 | 8 | 6 | 4 (0.600 m) | 8 (0.500 m) | -16.7 % | yes |" in text
    assert "**a patience of 2 stops the world's runs too early**" in text
    assert "**-20.0 % [-20.0, -20.0]**" in text
    written = write_every_pass(every, tmp_path / "converged", 5, [1], tmp_path / "docs")
    assert [p.name for p in written][-1] == "study_every_pass.png" and written[-1].stat().st_size


def test_an_every_pass_run_that_keeps_the_same_epoch_is_not_too_early(tmp_path: Path) -> None:
    plain = torch.linspace(0.5, 1.5, len(LABELS))
    every = cached_world(tmp_path, plain, [*PREFIX, 0.64, 0.61, 0.63])
    budget = SyntheticBudget.converged(patience=2)
    checks = patience_checks(every, [1], budget)
    text = every_pass_markdown(checks, [], budget)
    assert "a patience of 2 does not stop the world's runs too early" in text
    assert "| 4 (0.600 m) | 4 (0.600 m) | +0.0 % | no |" in text


def test_without_every_pass_runs_the_page_says_so(tmp_path: Path) -> None:
    fake_world(tmp_path / "converged", {"0": {1: torch.ones(len(LABELS))}})
    written = write_every_pass(tmp_path / "every_pass", tmp_path / "converged", 5, [1], tmp_path)
    assert [p.name for p in written] == ["study_every_pass.md", "study_every_pass.csv"]
    assert (tmp_path / "study_every_pass.md").read_text() == "No every-pass run is cached yet.\n"
    with open(tmp_path / "study_every_pass.csv") as file:
        assert list(csv.reader(file))[1:] == []


def test_a_budget_without_patience_cannot_be_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no patience"):
        patience_checks(tmp_path, [1], SyntheticBudget())
