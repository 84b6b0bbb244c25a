"""The report tests' shared runs, their tables and a written report (module-scoped)."""

from __future__ import annotations

from pathlib import Path

import pytest
from _report_cases import run_a, run_b

from examples.sail.report import RunPredictions, compute_tables, write_report


@pytest.fixture(scope="module")
def runs() -> list[RunPredictions]:
    return [run_a(), run_b()]


@pytest.fixture(scope="module")
def tables(runs: list[RunPredictions]) -> dict:
    return compute_tables(runs)


@pytest.fixture(scope="module")
def report(runs: list[RunPredictions], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_report(tmp_path_factory.mktemp("report"), runs, "A vs B")
