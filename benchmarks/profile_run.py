"""Where a whole SAIL command spends its time: seconds per phase, for the same command on any
commit.

Run from a checkout (the phases are found by name, so the script runs unchanged on earlier
commits, e.g. from a ``git worktree`` with ``PYTHONPATH`` pointing at it)::

    python benchmarks/profile_run.py eth_ucy_benchmark --root ../shared/data/eth_ucy \\
        --out runs/probe --scenes eth --variants F --seeds 0
    python benchmarks/profile_run.py train --source eth_ucy --root ../shared/data/eth_ucy \\
        --scene hotel --epochs 1 --samples-per-epoch 16384 --out runs/hotel

The first argument names the entry point (``examples.sail.<name>``), the rest are its flags.
Each phase is timed exclusively (a phase called inside another counts only for itself), and
``start-up and the rest`` is the wall time of the whole process minus the phases: imports,
argument parsing, the momentum copy and everything not listed. The CPU is printed with the
table (``lscpu``'s model name), since figures from different machines do not compare.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import runpy
import sys
import time
from collections.abc import Callable
from typing import Any

from _timing import commit, cpu_name

sys.path.insert(0, os.getcwd())  # the checkout whose examples/ the command runs

# (phase, module, attribute): the functions to time, wherever the command calls them
PHASES = (
    ("data: read the split", "examples.sail.data.eth_ucy", "EthUcySource.samples"),
    ("data: read the split", "examples.sail.data.nuscenes_source", "NuScenesSource.samples"),
    ("data: attributes and scenes", "examples.sail.data.prepared", "prepare"),
    ("set-up: trainer", "examples.sail.training.trainer", "Trainer.__init__"),
    ("training epochs", "examples.sail.training.trainer", "Trainer.train_epoch"),
    ("mode-scorer refit", "examples.sail.training.trainer", "Trainer.refit_mode_scorer"),
    ("evaluation (validation, test)", "examples.sail.model.errors", "predict"),
    ("writing results", "examples.sail.training.checkpoints", "save_checkpoint"),
    ("writing results", "examples.sail.studies.run_cache", "save_result"),
)

_totals: dict[str, float] = {}
_calls: dict[str, int] = {}
_stack: list[list[float]] = []  # per open phase: [start, time spent in nested phases]


def _timed(phase: str, function: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        _stack.append([time.perf_counter(), 0.0])
        try:
            return function(*args, **kwargs)
        finally:
            start, nested = _stack.pop()
            spent = time.perf_counter() - start
            _totals[phase] = _totals.get(phase, 0.0) + spent - nested
            _calls[phase] = _calls.get(phase, 0) + 1
            if _stack:
                _stack[-1][1] += spent

    return wrapper


def _patch() -> None:
    """Wrap every phase function, in its module and wherever it was imported by name."""
    for phase, module_name, attribute in PHASES:
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        owner: Any = module
        *path, name = attribute.split(".")
        for part in path:
            owner = getattr(owner, part, None)
        original = getattr(owner, name, None) if owner is not None else None
        if original is None:
            continue
        wrapped = _timed(phase, original)
        setattr(owner, name, wrapped)
        if not path:  # a function: also where other modules imported it
            for other in list(sys.modules.values()):
                if getattr(other, "__name__", "").startswith("examples.") and (
                    getattr(other, name, None) is original
                ):
                    setattr(other, name, wrapped)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("entry", help="examples.sail.<entry>, e.g. train or eth_ucy_benchmark")
    parser.add_argument("flags", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    os.environ.setdefault("TQDM_DISABLE", "1")
    start = time.perf_counter()
    importlib.import_module("examples.sail.studies.eth_ucy_runs")  # the phases' modules
    importlib.import_module("examples.sail.report.evaluate")
    _patch()
    sys.argv = [f"examples.sail.{args.entry}", *args.flags]
    runpy.run_module(f"examples.sail.{args.entry}", run_name="__main__", alter_sys=True)
    wall = time.perf_counter() - start
    print(f"\nphases of `{args.entry} {' '.join(args.flags)}` on {cpu_name()}")
    print(f"commit: {commit()}")
    print("| phase | seconds | calls |\n| --- | ---: | ---: |")
    for phase in dict.fromkeys(phase for phase, _, _ in PHASES):
        if phase in _totals:
            print(f"| {phase} | {_totals[phase]:.1f} | {_calls[phase]} |")
    rest = wall - sum(_totals.values())
    print(f"| start-up and the rest | {rest:.1f} | |\n| **whole process** | **{wall:.1f}** | |")


if __name__ == "__main__":
    main()
