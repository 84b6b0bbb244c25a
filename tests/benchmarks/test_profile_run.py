"""The whole-run profiler times functions by where they live: each of its phases must name a
function that exists (a function that moved would silently drop out of the profile)."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _profile_run():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(
        "profile_run", ROOT / "benchmarks" / "profile_run.py"
    )
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.mark.parametrize("phase", _profile_run().PHASES, ids=lambda phase: f"{phase[1]}:{phase[2]}")
def test_each_phase_names_a_function_that_exists(phase: tuple[str, str, str]) -> None:
    _, module_name, attribute = phase
    if module_name.endswith("nuscenes_source"):
        pytest.importorskip("nuscenes", reason="the nuScenes source needs the nuscenes extra")
    owner = importlib.import_module(module_name)
    for part in attribute.split("."):
        assert hasattr(owner, part), f"{module_name}.{attribute}"
        owner = getattr(owner, part)
    assert callable(owner)
