"""The SAIL long-tail report's tables, each against a NumPy-loop oracle; comparisons and
bad inputs.

The data and the oracle: `_report_cases`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from _report_cases import (
    CATEGORY_NAMES,
    K,
    N,
    T,
    assert_table,
    make_run,
    oracle_errors,
    oracle_subsets,
    run_a,
)

from examples.sail.report import RunPredictions, compute_tables, horizon_steps

# ---------------------------------------------------------------- horizons


def test_horizons_are_whole_seconds_and_the_final_step() -> None:
    assert horizon_steps(0.5, 12) == [(float(s), 2 * s) for s in range(1, 7)]
    assert horizon_steps(0.4, 12) == [(2.0, 5), (4.0, 10), (4.8, 12)]
    assert horizon_steps(0.5, 4) == [(1.0, 2), (2.0, 4)]
    assert horizon_steps(0.5, 1) == [(0.5, 1)]
    with pytest.raises(ValueError, match="dt"):
        horizon_steps(0.0, 12)
    with pytest.raises(ValueError, match="steps"):
        horizon_steps(0.5, 0)


# ---------------------------------------------------------------- the tables


def test_overall_by_hand_k1_keeps_the_most_probable_mode_and_mr_criteria_differ() -> None:
    # sample 0: the most probable mode (index 2) is 2.5 m off, the others exact;
    # sample 1: every mode 3 m off at step 0 and 0.5 m off afterwards
    future = torch.zeros(2, 4, 2)
    positions = torch.zeros(2, 3, 4, 2)
    positions[0, 2, :, 0] = 2.5
    positions[1, :, :, 0] = 0.5
    positions[1, :, 0, 0] = 3.0
    run = RunPredictions(
        name="hand",
        positions=positions,
        probs=torch.tensor([[0.2, 0.3, 0.5], [0.6, 0.3, 0.1]]),
        future=future,
        future_valid=torch.ones(2, 4, dtype=torch.bool),
        history=torch.zeros(2, 2, 2),
        history_valid=torch.ones(2, 2, dtype=torch.bool),
        neighbours=torch.zeros(2, 0, 2, 2),
        neighbours_valid=torch.zeros(2, 0, 2, dtype=torch.bool),
        error_rank=torch.tensor([1.0, 2.0]),
        collision_risk=torch.tensor([0.0, 0.1]),
        categories=torch.tensor([0, 0]),
        dt=0.5,
        tokens=("s0", "s1"),
    )
    overall = compute_tables([run])["overall"]["hand"]
    ade_1 = (2.5 + (3.0 + 3 * 0.5) / 4) / 2
    assert overall == pytest.approx(
        {
            "minADE_1": ade_1,
            "minFDE_1": (2.5 + 0.5) / 2,
            "minADE_3": (0.0 + 1.125) / 2,
            "minFDE_3": (0.0 + 0.5) / 2,
            "MR_1_final": 0.5,  # sample 0's most probable mode ends 2.5 m off
            "MR_1_any": 1.0,
            "MR_3_final": 0.0,
            "MR_3_any": 0.5,  # sample 1 is 3 m off at step 0
            "count": 2.0,
        }
    )


def test_mode_ranking_by_hand() -> None:
    # sample 0: mode 1 is exact and the most probable; sample 1: mode 0 is exact, mode 2 the
    # most probable; sample 2 has no valid step and is left out
    future = torch.zeros(3, 2, 2)
    positions = torch.ones(3, 3, 2, 2)
    positions[0, 1] = 0.0
    positions[1, 0] = 0.0
    probs = torch.tensor([[0.2, 0.5, 0.3], [0.1, 0.2, 0.7], [1 / 3, 1 / 3, 1 / 3]])
    valid = torch.ones(3, 2, dtype=torch.bool)
    valid[2] = False
    run = RunPredictions(
        name="hand", positions=positions, probs=probs, future=future, future_valid=valid,
        history=torch.zeros(3, 2, 2), history_valid=torch.ones(3, 2, dtype=torch.bool),
        neighbours=torch.zeros(3, 0, 2, 2), neighbours_valid=torch.zeros(3, 0, 2, dtype=torch.bool),
        error_rank=torch.tensor([1.0, 2.0, 3.0]), collision_risk=torch.zeros(3),
        categories=torch.zeros(3, dtype=torch.int64), dt=0.5, tokens=("a", "b", "c"),
    )  # fmt: skip
    tables = compute_tables([run])
    assert tables["mode_ranking"]["hand"] == pytest.approx(
        {"cross_entropy": -(math.log(0.5) + math.log(0.1)) / 2, "best_first": 0.5, "count": 2.0}
    )
    one_mode = RunPredictions(**{**vars(run), "name": "one", "positions": positions[:, :1],
                                 "probs": torch.ones(3, 1)})  # fmt: skip
    assert "one" not in compute_tables([one_mode])["mode_ranking"]


def test_overall_matches_the_oracle(runs: list[RunPredictions], tables: dict) -> None:
    for run in runs:
        row = tables["overall"][run.name]
        # K = 3 caps k = 5 and k = 10
        errors = {f"{metric}_{k}" for metric in ("minADE", "minFDE") for k in (1, 3)}
        misses = {f"MR_{k}_{criterion}" for k in (1, 3) for criterion in ("final", "any")}
        assert set(row) == errors | misses | {"count"}
        assert row["count"] == 99
        for k in (1, 3):
            ade, fde, final, anywhere = oracle_errors(run, T, k)
            assert row[f"minADE_{k}"] == pytest.approx(np.mean(list(ade.values())))
            assert row[f"minFDE_{k}"] == pytest.approx(np.mean(list(fde.values())))
            assert row[f"MR_{k}_final"] == pytest.approx(np.mean(list(final.values())))
            assert row[f"MR_{k}_any"] == pytest.approx(np.mean(list(anywhere.values())))
    # misses: 6 and 42 at the end, 5 as well at step 1
    assert tables["overall"]["A"]["MR_3_final"] == pytest.approx(2 / 99)
    assert tables["overall"]["A"]["MR_3_any"] == pytest.approx(3 / 99)


def test_by_error_ranks_by_the_baseline_error(runs: list[RunPredictions], tables: dict) -> None:
    rank = {i: float(runs[0].error_rank[i]) for i in range(N) if runs[0].future_valid[i].any()}
    subsets = oracle_subsets(rank)
    assert subsets["Top 1%"] == [42]  # 99 ranks higher but has no valid step
    for run in runs:
        ade, fde, _, _ = oracle_errors(run, T, K)
        assert_table(tables["by_error"][run.name], subsets, ade, fde)
    assert tables["by_error"]["A"]["Top 1%"]["minFDE"] == pytest.approx(10.0)
    assert tables["by_error"]["B"]["Top 1%"]["minFDE"] == pytest.approx(0.0)


def test_by_error_over_a_shorter_horizon(runs: list[RunPredictions]) -> None:
    """The paper's Table 2 reads 2 s of a 6 s prediction on nuScenes: ``error_horizon``."""
    tables = compute_tables(runs, error_horizon=1.0)
    assert tables["error_steps"] == 2 and tables["error_horizon"] == "1 s"
    for run in runs:
        ade, fde, _, _ = oracle_errors(run, 2, K)
        subsets = oracle_subsets({i: float(run.error_rank[i]) for i in ade})
        assert_table(tables["by_error"][run.name], subsets, ade, fde)
    full = compute_tables(runs)
    assert full["error_steps"] == T
    assert tables["by_error"]["A"]["All"]["minFDE"] != full["by_error"]["A"]["All"]["minFDE"]
    for bad in (0.0, 0.7, 2.5, -1.0):
        with pytest.raises(ValueError, match="error_horizon"):
            compute_tables(runs, error_horizon=bad)


def test_by_risk_per_horizon(runs: list[RunPredictions], tables: dict) -> None:
    assert tables["horizons"] == {"1 s": 2, "2 s": 4}
    tops = {"1 s": [13], "2 s": [98]}  # 98 has no valid step within 1 s
    for label, steps in tables["horizons"].items():
        for run in runs:
            ade, fde, _, _ = oracle_errors(run, steps, K)
            subsets = oracle_subsets({i: float(run.collision_risk[i]) for i in ade})
            assert subsets["Top 1%"] == tops[label]
            assert_table(tables["by_risk"][label][run.name], subsets, ade, fde)
    assert tables["by_risk"]["1 s"]["A"]["All"]["count"] == 98
    assert tables["by_risk"]["2 s"]["A"]["Rest"]["count"] == 94


def test_by_category_per_horizon(runs: list[RunPredictions], tables: dict) -> None:
    for label, steps in tables["horizons"].items():
        for run in runs:
            ade, fde, _, _ = oracle_errors(run, steps, K)
            subsets = {name: [] for name in CATEGORY_NAMES.values()}
            for i in ade:
                subsets[CATEGORY_NAMES[int(run.categories[i])]].append(i)
            subsets["All"] = list(ade)
            table = tables["by_category"][label][run.name]
            assert set(table) == set(subsets)
            for name, members in subsets.items():
                assert table[name]["count"] == len(members)
                if members:
                    assert table[name]["minADE"] == pytest.approx(
                        np.mean([ade[i] for i in members])
                    )
                    assert table[name]["minFDE"] == pytest.approx(
                        np.mean([fde[i] for i in members])
                    )
    # the only turn (98) is out of the 1 s horizon: an empty cell, never a NaN
    assert tables["by_category"]["1 s"]["A"]["High Curvature Turn"] == {"count": 0.0}
    assert tables["by_category"]["2 s"]["A"]["High Curvature Turn"]["count"] == 1


def test_worst_case_ranks_each_model_by_its_own_error(
    runs: list[RunPredictions], tables: dict
) -> None:
    assert tables["worst_case_k"] == {"A": 3, "B": 3}
    worst = {}
    for run in runs:
        ade, fde, _, _ = oracle_errors(run, T, 3)
        subsets = oracle_subsets(fde, top_only=True)
        worst[run.name] = subsets["Top 1%"]
        assert_table(tables["worst_case"][run.name], subsets, ade, fde)
    assert worst == {"A": [42], "B": [17]}
    assert tables["worst_case"]["A"]["Top 1%"]["minFDE"] == pytest.approx(10.0)
    assert tables["worst_case"]["B"]["Top 1%"]["minADE"] == pytest.approx(20.0)


def test_error_curve_reaches_all_at_100_percent(tables: dict) -> None:
    curve = tables["error_curve"]["A"]
    assert len(curve) == 100
    assert curve["Top 1%"]["minFDE"] == pytest.approx(10.0)
    every = tables["by_error"]["A"]["All"]
    assert curve["Top 100%"] == pytest.approx({"minFDE": every["minFDE"], "count": every["count"]})


# ---------------------------------------------------------------- comparisons and inputs


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda run: replace(run, tokens=tuple(reversed(run.tokens))), "different samples"),
        (lambda run: replace(run, dt=0.4), "different dt"),
        (
            lambda run: replace(
                run,
                positions=run.positions[:, :, :3],
                future=run.future[:, :3],
                future_valid=run.future_valid[:, :3],
            ),
            "horizons",
        ),
        (lambda run: replace(run, error_rank=run.error_rank.flip(0)), "error_rank"),
        (lambda run: replace(run, future=run.future + 1), "ground truth"),
        (lambda run: replace(run, name="A"), "distinct"),
    ],
)
def test_runs_that_differ_in_their_samples_cannot_be_compared(change, message: str) -> None:
    first = make_run("A")
    with pytest.raises(ValueError, match=message):
        compute_tables([first, change(make_run("B"))])


BAD_INPUTS = {
    "positions with 3 coordinates": lambda r: {"positions": torch.zeros(N, K, T, 3)},
    "probs of another K": lambda r: {"probs": torch.full((N, K + 1), 1 / (K + 1))},
    "NaN in the future": lambda r: {
        "future": r.future.clone().index_fill_(0, torch.tensor([3]), math.nan)
    },
    "inf in positions": lambda r: {"positions": r.positions.clone().fill_(math.inf)},
    "probs summing to 0.9": lambda r: {"probs": r.probs * 0.9},
    "negative probs": lambda r: {"probs": r.probs * torch.tensor([2.0, -0.5, -0.5])},
    "integer positions": lambda r: {"positions": r.positions.long()},
    "float validity": lambda r: {"future_valid": r.future_valid.double()},
    "unknown category": lambda r: {"categories": r.categories.clone().fill_(7)},
    "float categories": lambda r: {"categories": r.categories.double()},
    "neighbours of another T_h": lambda r: {"neighbours": torch.zeros(N, 2, 4, 2)},
    "error_rank too long": lambda r: {"error_rank": torch.zeros(N + 1)},
    "tokens too short": lambda r: {"tokens": r.tokens[:-1]},
    "duplicate tokens": lambda r: {"tokens": ("same",) * N},
    "zero dt": lambda r: {"dt": 0.0},
    "NaN dt": lambda r: {"dt": math.nan},
    "NaN ARI": lambda r: {"stability": ((1, math.nan),)},
    "empty name": lambda r: {"name": " "},
    "a list for a tensor": lambda r: {"error_rank": r.error_rank.tolist()},
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_inputs_raise_value_errors(case: str) -> None:
    run = make_run()
    with pytest.raises(ValueError):
        replace(run, **BAD_INPUTS[case](run))


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    run = run_a()
    path = tmp_path / "run" / "predictions.pt"
    run.save(path)
    state = torch.load(path, weights_only=True)
    assert isinstance(state, dict) and state["name"] == "A"
    loaded = RunPredictions.load(path)
    for field in ("name", "dt", "tokens", "stability"):
        assert getattr(loaded, field) == getattr(run, field)
    for field in ("positions", "probs", "future", "future_valid", "history", "history_valid"):
        assert torch.equal(getattr(loaded, field), getattr(run, field))
    for field in ("neighbours", "neighbours_valid", "error_rank", "collision_risk", "categories"):
        assert torch.equal(getattr(loaded, field), getattr(run, field))
    torch.save({"model": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a RunPredictions"):
        RunPredictions.load(tmp_path / "other.pt")
