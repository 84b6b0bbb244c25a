"""Pooled ETH/UCY tails with paired intervals, from the benchmark's cache."""

from __future__ import annotations

from pathlib import Path

import pytest
from _eth_ucy_cache import fake_cache

from examples.sail.studies import eth_ucy_report as eth_report
from examples.sail.studies import eth_ucy_runs as bench
from examples.sail.studies.pooled import pooled_changes, pooled_errors, pooled_rankings


def test_the_pooled_windows_are_the_scenes_in_order(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    errors = pooled_errors(tmp_path, ["eth", "hotel"], "F", 1)
    assert errors.shape == (200,) and float(errors[99]) == 5.0 and float(errors[0]) == 1.5
    assert pooled_errors(tmp_path, ["eth", "hotel"], "F", 7) is None


def test_pooled_changes_by_constant_velocity_and_by_a_heldout_plain_seed(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    scenes = ["eth", "hotel"]
    rankings = pooled_rankings(tmp_path, scenes, heldout_seed=1)
    assert set(rankings) == {"cv", "plain_heldout"}
    table = pooled_changes(tmp_path, scenes, "F", [0], rankings, resamples=200)
    seeds, windows, change = table["cv"]["Top 1%"]
    # the two hardest windows by cv are each scene's last one: F 5 m against 0's 10 m
    assert (seeds, windows) == (1, 2) and change == pytest.approx((-50.0, -50.0, -50.0))
    seeds, windows, change = table["cv"]["All"]
    assert windows == 200
    assert change.percent == pytest.approx(100 * ((0.5 * 99 + 5) / (99 + 10) - 1))
    assert change.low <= change.percent <= change.high
    assert pooled_changes(tmp_path, scenes, "A", [0], rankings) == {}


def test_the_report_has_a_pooled_section(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    rows = eth_report.collect(tmp_path, ["eth", "hotel"])
    text = eth_report.pooled_report(rows, tmp_path, ["eth", "hotel"], heldout_seed=None)
    assert "| F | `cv` | 2 | -50.0 [-50.0, -50.0] |" in text
    assert "plain_heldout" not in text
    text = eth_report.pooled_report(rows, tmp_path, ["eth", "hotel"], heldout_seed=1)
    assert "| F | `plain_heldout` | 1 |" in text and "| F | `cv` | 1 |" in text
