"""The SAIL long-tail report tests' data and their NumPy-loop oracle.

The data: N = 100 samples, K = 3 modes, T = 4 steps of 0.5 s (horizons 1 s and 2 s). Ground
truth moves along +x; modes sit within 1 m of it (no miss) except constructed samples:

* 5: every mode 3 m off at step 1, 0.5 m off at the end (a miss only for the any-step MR);
* 6: every mode 3 m off throughout (a miss for both criteria);
* 42: every mode 10 m off (the largest error; the top of ``error_rank`` among evaluated);
* 7: its last step is invalid; 98: only steps 2-3 valid (out of the 1 s horizon, the top of
  ``collision_risk`` and the only high-curvature turn); 99: no valid step (never evaluated,
  though it tops both rankings).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from examples.sail.report import RunPredictions

N, K, T, DT = 100, 3, 4, 0.5
PERCENTS = (1, 2, 3, 4, 5)
CATEGORY_NAMES = {
    0: "Normal",
    1: "Abrupt Acceleration",
    2: "Abrupt Deceleration",
    3: "Abrupt Lane Change",
    4: "High Curvature Turn",
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_run(
    name: str = "A", worst: int = 42, offset: float = 10.0, stability: tuple = ()
) -> RunPredictions:
    """The data of the module docstring; ``worst`` is the sample whose modes are ``offset`` off."""
    rng = np.random.default_rng(0)
    speed = rng.uniform(0.5, 2.0, N)
    future = np.zeros((N, T, 2))
    future[:, :, 0] = speed[:, None] * np.arange(1, T + 1)
    offsets = rng.uniform(-0.7, 0.7, (N, K, T, 2))
    offsets[5] = 0.0
    offsets[5, :, :, 0] = 0.5
    offsets[5, :, 1, 0] = 3.0
    offsets[6] = 0.0
    offsets[6, :, :, 0] = 3.0
    offsets[worst] = 0.0
    offsets[worst, :, :, 0] = offset
    if worst != 42:  # the other run predicts sample 42 exactly
        offsets[42] = 0.0
    positions = future[:, None] + offsets
    future_valid = np.ones((N, T), dtype=bool)
    future_valid[7, 3] = False
    future_valid[98, :2] = False
    future_valid[99] = False
    probs = np.stack([rng.permutation([0.5, 0.3, 0.2]) for _ in range(N)])
    error_rank = rng.permutation(N).astype(float)
    error_rank[42], error_rank[99] = 500.0, 1000.0
    risk = rng.uniform(0.0, 1.0, N)
    risk[13], risk[98], risk[99] = 5.0, 10.0, 20.0
    categories = np.arange(N) % 4
    categories[98] = 4
    history = np.zeros((N, 3, 2))
    history[:, :, 0] = -speed[:, None] * np.array([2.0, 1.0, 0.0])
    history_valid = np.ones((N, 3), dtype=bool)
    history_valid[0, 0] = False
    neighbours = rng.uniform(-5, 5, (N, 2, 3, 2))
    neighbours_valid = rng.uniform(size=(N, 2, 3)) > 0.3
    return RunPredictions(
        name=name,
        positions=torch.tensor(positions),
        probs=torch.tensor(probs),
        future=torch.tensor(future),
        future_valid=torch.tensor(future_valid),
        history=torch.tensor(history),
        history_valid=torch.tensor(history_valid),
        neighbours=torch.tensor(neighbours * neighbours_valid[..., None]),
        neighbours_valid=torch.tensor(neighbours_valid),
        error_rank=torch.tensor(error_rank),
        collision_risk=torch.tensor(risk),
        categories=torch.tensor(categories, dtype=torch.int64),
        dt=DT,
        tokens=tuple(f"scene-{i // 10}/sample-{i}" for i in range(N)),
        stability=stability,
    )


def run_a() -> RunPredictions:
    return make_run("A", stability=((10, 0.2), (15, 0.8), (20, 0.95)))


def run_b() -> RunPredictions:
    """Sample 42 exact, sample 17 its worst instead (20 m off), no EFC."""
    return make_run("B", worst=17, offset=20.0)


# ---------------------------------------------------------------- the oracle (NumPy loops)


def oracle_errors(run: RunPredictions, steps: int, k: int) -> tuple[dict, dict, dict, dict]:
    """minADE, minFDE, final- and any-step misses per evaluated sample (index -> value)."""
    pos, probs = run.positions.numpy(), run.probs.numpy()
    gt, valid = run.future.numpy(), run.future_valid.numpy()
    ade, fde, final, anywhere = {}, {}, {}, {}
    for i in range(len(gt)):
        kept = [t for t in range(steps) if valid[i, t]]
        if not kept:
            continue
        modes = np.argsort(-probs[i])[:k]
        distances = [[math.dist(pos[i, m, t], gt[i, t]) for t in kept] for m in modes]
        ade[i] = min(sum(d) / len(d) for d in distances)
        fde[i] = min(d[-1] for d in distances)
        final[i] = float(all(d[-1] > 2.0 for d in distances))
        anywhere[i] = float(all(max(d) > 2.0 for d in distances))
    return ade, fde, final, anywhere


def oracle_subsets(rank: dict, top_only: bool = False) -> dict[str, list[int]]:
    """Top p % (ceil of p % of the evaluated samples), Rest and All by descending ``rank``."""
    ordered = sorted(rank, key=lambda i: -rank[i])
    n = len(ordered)
    subsets = {f"Top {p}%": ordered[: -(-p * n // 100)] for p in PERCENTS}
    if not top_only:
        subsets["Rest"] = ordered[-(-5 * n // 100) :]
    subsets["All"] = ordered
    return subsets


def assert_table(table: dict, subsets: dict[str, list[int]], ade: dict, fde: dict) -> None:
    assert list(table) == list(subsets)
    for name, members in subsets.items():
        assert table[name]["count"] == len(members)
        assert table[name]["minADE"] == pytest.approx(np.mean([ade[i] for i in members]))
        assert table[name]["minFDE"] == pytest.approx(np.mean([fde[i] for i in members]))
