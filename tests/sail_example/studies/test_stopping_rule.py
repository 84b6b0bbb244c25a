"""The stopping rule replayed on a validation curve: where it stops, and which cached runs of
another rule it accepts as its own."""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from pathlib import Path

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from examples.sail.studies.run_cache import is_cached, save_result
from examples.sail.studies.stopping import ends_alike, stopping_point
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
        for folder in (
            "synthetic_converged",
            "synthetic_converged_patience6",
            "synthetic_converged_patience3",
            "eth_ucy_converged",
        )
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
        assert ends_alike(result, epochs=rule["epochs"], **{k: rule[k] for k in RULE}), path


def test_an_empty_curve_has_no_stopping_point() -> None:
    with pytest.raises(ValueError, match="at least one epoch"):
        stopping_point([], min_epochs=0, patience=1)


RULE = ("min_epochs", "patience")


def run_of(curve: list[float]) -> dict[str, object]:
    """A finished run that trained every epoch of ``curve``, its best epoch kept."""
    kept = min(range(len(curve)), key=lambda i: curve[i]) + 1
    return {"val_curve": curve, "epoch": kept, "trained_epochs": len(curve)}


# patience 2 stops this curve after epoch 5, keeping epoch 3; patience 3 would go on
STOPPED = [1.0, 0.8, 0.6, 0.7, 0.65]


@pytest.mark.parametrize(
    ("curve", "epochs", "patience", "alike"),
    [
        (STOPPED, 10, 2, True),  # the rule that stopped it
        (STOPPED, 10, 3, False),  # a longer patience trains on past the curve's end
        (STOPPED, 10, 1, False),  # a shorter one stops after epoch 4
        (STOPPED, 5, 3, True),  # the curve reached the cap: every longer patience's run
        (STOPPED, 5, 100, True),
        ([1.0, 0.9, 0.8], 3, 1, True),  # improved to the cap: any patience
        ([1.0, 0.9, 0.8], 4, 1, False),  # short of the cap and never stopped
    ],
)
def test_a_run_ends_alike_under_a_rule_that_stops_where_it_stopped(
    curve: list[float], epochs: int, patience: int, alike: bool
) -> None:
    assert ends_alike(run_of(curve), epochs=epochs, min_epochs=2, patience=patience) is alike


def test_a_run_without_its_curve_ends_alike_under_no_other_rule() -> None:
    result = run_of(STOPPED)
    for broken in ({**result, "val_curve": []}, {**result, "trained_epochs": 6}):
        assert not ends_alike(broken, epochs=10, min_epochs=2, patience=2)
    del result["val_curve"]
    assert not ends_alike(result, epochs=10, min_epochs=2, patience=2)


def test_a_run_of_another_patience_is_cached_when_its_curve_ends_alike(tmp_path: Path) -> None:
    """A world run that trained to the cap under patience 6 is the every-pass rule's run; one
    that patience 6 stopped early is not; nor is any run of another training budget."""
    every_pass = SyntheticBudget.converged()
    patience_6 = replace(every_pass, patience=6)
    full = tmp_path / "0-s1.pt"
    curve = [1.0 - 0.01 * e for e in range(every_pass.epochs)]
    save_result({"budget": asdict(patience_6), **run_of(curve)}, full)
    assert is_cached(full, every_pass) and is_cached(full, patience_6)
    assert not is_cached(full, replace(every_pass, warmup_epochs=2))  # another training
    lost = tmp_path / "0-s2.pt"  # a run of a budget field that the budget no longer has
    save_result({"budget": {**asdict(patience_6), "dropped": 1}, **run_of(curve)}, lost)
    assert not is_cached(lost, every_pass) and not is_cached(lost, patience_6)
    early = tmp_path / "F-s1.pt"
    save_result({"budget": asdict(patience_6), **run_of([*curve[:7], *[2.0] * 6])}, early)
    assert is_cached(early, patience_6) and not is_cached(early, every_pass)
    assert not is_cached(tmp_path / "missing.pt", every_pass)
