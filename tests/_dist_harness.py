"""The multi-process tests' harness: spawn a scenario on gloo ranks, compare bit for bit.

The workers live in ``_dist_workers.py`` and ``_dist_efc_workers.py`` (spawned children import
them by name); the single-process references are computed in the parent tests, from the same
seeds.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import _dist_workers as workers
import pytest
import torch
import torch.multiprocessing as mp

WORLD = workers.WORLD_SIZE
SPAWN_TIMEOUT_S = 120
LOSS_TOL = {"rtol": 1e-5, "atol": 1e-6}


def spawn(out_dir: Path, worker_name: str, *args: Any, world: int = WORLD) -> list[dict[str, Any]]:
    """Run ``workers.<worker_name>(rank, *args)`` on ``world`` gloo ranks; their results by rank."""
    out_dir.mkdir(parents=True, exist_ok=True)
    init_method = f"file://{out_dir / 'rendezvous'}"
    context = mp.spawn(
        workers.entry,
        args=(world, worker_name, init_method, str(out_dir), args),
        nprocs=world,
        join=False,
    )
    deadline = time.monotonic() + SPAWN_TIMEOUT_S
    while not context.join(timeout=0.5):  # re-raises a worker's exception with its traceback
        if time.monotonic() > deadline:
            for process in context.processes:
                if process.is_alive():
                    process.terminate()
            pytest.fail(f"{worker_name} did not finish within {SPAWN_TIMEOUT_S} s (deadlock?)")
    return [torch.load(out_dir / f"rank{r}.pt", weights_only=True) for r in range(world)]


def identical(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Same dtype, shape and values, bit for bit (NaN matches NaN)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.is_floating_point:
        return torch.equal(a.isnan(), b.isnan()) and torch.equal(
            a.nan_to_num(0.0), b.nan_to_num(0.0)
        )
    return torch.equal(a, b)


def assert_identical(a: torch.Tensor, b: torch.Tensor, what: str) -> None:
    assert identical(a, b), f"{what} differs:\n{a}\n{b}"


def rank_slices(batches: tuple[int, ...]) -> list[slice]:
    starts = [sum(batches[:r]) for r in range(len(batches))]
    return [slice(start, start + size) for start, size in zip(starts, batches, strict=True)]
