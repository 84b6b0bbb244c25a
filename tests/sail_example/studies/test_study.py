"""study.csv and the validation-only choice of the objective's options, from a fake cache."""

from __future__ import annotations

import csv
import math
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from _eth_ucy_cache import fake_cache
from hypothesis import given, settings
from hypothesis import strategies as st

from examples.sail.studies import eth_ucy_runs as bench
from examples.sail.studies.intervals import Change
from examples.sail.studies.run_cache import save_result
from examples.sail.studies.selection import (
    choose,
    selection_markdown,
    shared_seeds,
    val_changes,
)
from examples.sail.studies.study import COLUMNS, eth_ucy_rows, write_study

SCENES = ("eth", "hotel")


def test_the_rows_are_the_pooled_means_and_paired_changes(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    rows = eth_ucy_rows(tmp_path, heldout_seed=1, seeds=[0, 1], scenes=SCENES)
    assert len(rows) == 2 * 2 * 7  # (0, F) × (cv, plain_heldout) × the seven subsets
    cell = {(r["variant"], r["ranking"], r["subset"]): r for r in rows}
    top = cell[("F", "cv", "Top 1%")]
    # seed 0 only (seed 1 ranks); the two hardest windows by cv: F 5 m against 0's 10 m
    assert (top["n_seeds"], top["n_samples"], top["minFDE"], top["minADE"]) == (1, 2, 5.0, 2.5)
    assert top["change_pct"] == pytest.approx(-50.0)
    everything = cell[("F", "plain_heldout", "All")]
    assert everything["n_samples"] == 200
    assert everything["minFDE"] == pytest.approx((0.5 * 99 + 5) / 100)
    plain = cell[("0", "cv", "Top 1%")]
    assert (plain["minFDE"], plain["change_pct"], plain["ci_low_pct"]) == (10.0, 0.0, 0.0)
    paths = write_study(rows, tmp_path / "report")
    assert [p.name for p in paths] == [
        "study.csv", "study_tables.md", "study_headline.md", "study.png"
    ]  # fmt: skip
    with open(paths[0]) as file:
        read = list(csv.DictReader(file))
    assert tuple(read[0]) == COLUMNS and len(read) == len(rows)
    assert float(next(r for r in read if r["variant"] == "F")["change_pct"]) < 0
    text = paths[1].read_text()
    assert "### eth_ucy, half pass budget, ranking `cv`" in text and "-50.0 %" in text
    assert {row["budget"] for row in read} == {"half_pass"}
    headline = paths[2].read_text()  # F's change, its interval in bold only below 0
    assert "### ETH/UCY, pooled, half pass budget" in headline
    assert "| `F` | 1 | -50.0 % [-50.0, -50.0]" in headline.replace("**", "")


def test_converged_rows_carry_their_budget_and_the_curves_are_drawn(tmp_path: Path) -> None:
    from examples.sail.studies.curves import plot_curves, validation_curves
    from examples.sail.studies.study import CONVERGED, scene_folders

    fake_cache(tmp_path, bench.Budget.converged())
    rows = eth_ucy_rows(tmp_path, heldout_seed=1, seeds=[0, 1], scenes=SCENES, budget=CONVERGED)
    assert rows and {row["budget"] for row in rows} == {"converged"}
    panels = scene_folders(tmp_path, SCENES)
    assert plot_curves(panels, tmp_path / "curves.png") is None  # no curve yet
    for scene in SCENES:
        path = tmp_path / scene / "F-s0.pt"
        result = torch.load(path, weights_only=False)
        torch.save({**result, "val_curve": [0.5, 0.4, 0.45, 0.46], "epoch": 2}, path)
    curves = validation_curves(panels, ("0", "F"), [0, 1])
    assert set(curves) == {(scene, "F", 0) for scene in SCENES}
    assert curves["eth", "F", 0] == ([0.5, 0.4, 0.45, 0.46], 2)
    drawn = plot_curves(panels, tmp_path / "curves.png")
    assert drawn is not None and drawn.stat().st_size > 1000


def test_a_variant_without_variant_0_of_its_seed_is_left_out(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    for scene in SCENES:
        (tmp_path / scene / "0-s0.pt").unlink()
    rows = eth_ucy_rows(tmp_path, heldout_seed=1, seeds=[0, 1], scenes=SCENES)
    assert rows == []


def test_variant_0_alone_gives_no_table(tmp_path: Path) -> None:
    """A budget whose only runs are variant 0's (the generated world's first converged run)
    compares nothing: no rows, rather than a table of the reference alone."""
    fake_cache(tmp_path, bench.Budget())
    assert eth_ucy_rows(tmp_path, heldout_seed=1, seeds=[0, 1], scenes=SCENES)
    for scene in SCENES:
        (tmp_path / scene / "F-s0.pt").unlink()
    assert eth_ucy_rows(tmp_path, heldout_seed=1, seeds=[0, 1], scenes=SCENES) == []


def val_cache(out: Path, changes: dict[str, tuple[float, float]], seed: int = 0) -> None:
    """Val errors per variant of ``seed``: 100 windows per scene; a variant's ``(hard, easy)``
    scale of variant 0's errors on the hardest window (by cv) of each scene and on the others."""
    budget = asdict(bench.Budget())
    for scene in SCENES:
        rank = torch.arange(100, dtype=torch.float64)
        (out / scene).mkdir(parents=True, exist_ok=True)
        baselines = {"cv1": (rank, rank), "cv20": (rank, rank), "val_cv1": (rank, rank)}
        torch.save(baselines, out / scene / "baselines.pt")
        plain = 1.0 + rank / 100
        for variant, (hard, easy) in {"0": (1.0, 1.0), **changes}.items():
            fde = plain * easy
            fde[-1] = plain[-1] * hard
            val = {"ade": fde / 2, "fde": fde}
            result = {"ade": fde, "fde": fde, "val": val, "budget": budget}
            save_result(result, out / scene / f"{variant}-s{seed}.pt")


def test_the_choice_reads_validation_only_and_respects_the_all_limit(tmp_path: Path) -> None:
    # Fn: best tail but All +10 %; Fp: a smaller tail gain within the limit; F: no gain
    val_cache(tmp_path, {"F": (1.0, 1.0), "Fn": (0.5, 1.1), "Fp": (0.8, 1.0)})
    changes = val_changes(tmp_path, list(SCENES), ["F", "Fn", "Fp", "Fw"], [0], resamples=100)
    assert set(changes) == {"F", "Fn", "Fp"}  # Fw has no run
    assert changes["Fn"]["Top 1%"][2].percent == pytest.approx(-50.0)
    assert changes["Fn"]["All"][2].percent > 2.0
    assert choose(changes) == "Fp"
    assert choose(changes, max_all_pct=20.0) == "Fn"
    assert "| **Fp** | 1 |" in selection_markdown(changes, "Fp")
    for scene in SCENES:  # a run cached before validation errors were kept is no candidate
        result = torch.load(tmp_path / scene / "Fp-s0.pt", weights_only=False)
        del result["val"]
        save_result(result, tmp_path / scene / "Fp-s0.pt")
    assert set(val_changes(tmp_path, list(SCENES), ["F", "Fp"], [0], resamples=100)) == {"F"}


def test_every_candidate_is_compared_on_the_seeds_all_of_them_have(tmp_path: Path) -> None:
    # F has seeds 0 and 1, Fp seed 0 only: F's seed 1 (a large gain) must not count
    val_cache(tmp_path, {"F": (0.9, 1.0), "Fp": (0.8, 1.0)}, seed=0)
    val_cache(tmp_path, {"F": (0.1, 1.0)}, seed=1)
    assert shared_seeds(tmp_path, list(SCENES), ["F", "Fp", "Fw"], [0, 1]) == [0]
    changes = val_changes(tmp_path, list(SCENES), ["F", "Fp", "Fw"], [0, 1], resamples=100)
    assert {v: table["Top 1%"][0] for v, table in changes.items()} == {"F": 1, "Fp": 1}
    assert changes["F"]["Top 1%"][2].percent == pytest.approx(-10.0)
    assert choose(changes) == "Fp"
    # once Fp has seed 1 as well, both are compared on seeds 0 and 1
    val_cache(tmp_path, {"Fp": (0.8, 1.0)}, seed=1)
    changes = val_changes(tmp_path, list(SCENES), ["F", "Fp"], [0, 1], resamples=100)
    assert changes["F"]["Top 1%"][0] == 2
    assert changes["F"]["Top 1%"][2].percent == pytest.approx(-50.0)
    assert choose(changes) == "F"


def test_candidates_without_a_shared_seed_give_no_choice(tmp_path: Path) -> None:
    val_cache(tmp_path, {"F": (0.9, 1.0)}, seed=0)
    val_cache(tmp_path, {"Fp": (0.8, 1.0)}, seed=1)
    assert shared_seeds(tmp_path, list(SCENES), ["F", "Fp"], [0, 1]) == []
    assert val_changes(tmp_path, list(SCENES), ["F", "Fp"], [0, 1], resamples=100) == {}
    assert selection_markdown({}, "").startswith("No seed has")


def test_without_a_qualifying_candidate_the_lowest_all_is_chosen() -> None:
    def table(tail: float, everything: float) -> dict[str, tuple[int, int, Change]]:
        return {"Top 1%": (1, 2, Change(tail, tail, tail)),
                "All": (1, 200, Change(everything, everything, everything))}  # fmt: skip

    assert choose({"F": table(-9.0, 5.0), "Fp": table(-1.0, 3.0)}) == "Fp"
    with pytest.raises(ValueError, match="no candidate"):
        choose({})


def test_the_kept_epochs_are_counted(tmp_path: Path) -> None:
    from examples.sail.studies.kept_epochs import selected_epochs
    from examples.sail.studies.study import scene_folders

    assert selected_epochs(scene_folders(tmp_path, SCENES).values(), [0], ("F",)) == (
        "No run is cached yet.\n"
    )
    fake_cache(tmp_path, bench.Budget())
    for scene, epoch in (("eth", 3), ("hotel", 8)):
        path = tmp_path / scene / "F-s0.pt"
        save_result(torch.load(path, weights_only=False) | {"epoch": epoch}, path)
    table = selected_epochs(scene_folders(tmp_path, SCENES).values(), [0], ("F",))
    assert "| F | 2 | 8 | 3: 1, 8: 1 | 50 % | – |" in table  # no curve recorded
    assert "| all |" not in table  # one variant: its own row is the total
    curves = {"eth": [1.0, 0.9, 0.8, 0.85, 0.9, 0.9, 0.9, 0.72], "hotel": [1.0, 0.5]}
    for scene, epoch in (("eth", 8), ("hotel", 2)):
        path = tmp_path / scene / "0-s0.pt"
        result = torch.load(path, weights_only=False)
        save_result(result | {"epoch": epoch, "val_curve": curves[scene]}, path)
    table = selected_epochs(scene_folders(tmp_path, SCENES).values(), [0], ("0", "F"))
    # eth: the last eighth (1 of 8 epochs) lowers the best 0.8 to 0.72, -10 %; hotel: 0.5
    # after 1.0, -50 %; F recorded no curve
    falls = "-30.0 % (-50.0 to -10.0)"
    assert table.splitlines()[-3:] == [
        f"| 0 | 2 | 8 | 2: 1, 8: 1 | 50 % | {falls} |",
        "| F | 2 | 8 | 3: 1, 8: 1 | 50 % | – |",
        f"| all | 4 | 8 | 2: 1, 3: 1, 8: 2 | 50 % | {falls} |",
    ]


def literal_last_eighth(curve: list[float]) -> float | None:
    """`last_eighth_change` written out: the running best before the last eighth and after."""
    n = len(curve)
    if n < 2:
        return None
    tail = max(1, round(n / 8))
    before = curve[0]
    for value in curve[1 : n - tail]:
        before = value if value < before else before
    best = before
    for value in curve[n - tail :]:
        best = value if value < best else best
    return 100 * (best - before) / before


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.05, 5.0), min_size=0, max_size=120))
def test_the_last_eighth_change_is_the_definition_written_out(curve: list[float]) -> None:
    from examples.sail.studies.kept_epochs import last_eighth_change

    change, literal = last_eighth_change(curve), literal_last_eighth(curve)
    if literal is None:
        assert change is None
    else:
        assert change is not None and change <= 0.0
        assert math.isclose(change, literal, rel_tol=1e-9, abs_tol=1e-9)


def test_the_last_eighth_of_a_cap_of_48_is_its_last_6_epochs() -> None:
    from examples.sail.studies.kept_epochs import last_eighth_change

    curve = [1.0] * 42 + [0.9] * 6
    assert math.isclose(last_eighth_change(curve), -10.0)  # type: ignore[arg-type]
    assert last_eighth_change([*curve[:41], 0.9, *[1.0] * 6]) == 0.0  # the best came before


def test_the_tables_say_when_their_rows_average_over_different_seeds() -> None:
    from examples.sail.studies.study import study_markdown

    def row(variant: str, n_seeds: int) -> dict[str, object]:
        return {"dataset": "eth_ucy", "budget": "converged", "ranking": "cv", "subset": "All",
                "variant": variant, "n_seeds": n_seeds, "n_samples": 10, "minFDE": 1.0,
                "change_pct": -1.0, "ci_low_pct": -2.0, "ci_high_pct": 0.0}  # fmt: skip

    note = "Each row's minFDE averages over its own seeds"
    assert note not in study_markdown([row("0", 5), row("F", 5)])
    text = study_markdown([row("0", 5), row("F", 5), row("Fp", 2)])
    assert note in text and "A one-seed interval" not in text
    assert "A one-seed interval" in study_markdown([row("0", 5), row("Fn", 1)])


def test_the_shared_cap_of_a_world_cache_is_read_from_its_runs(tmp_path: Path) -> None:
    from examples.sail.studies.study import shared_cap

    for name, cap in (("0-s0.pt", 48), ("F-s0.pt", 48)):
        save_result({"budget": {"epochs": cap}}, tmp_path / name)
    save_result({"labels": []}, tmp_path / "baselines.pt")  # not a run
    assert shared_cap(tmp_path) == 48
    save_result({"budget": {"epochs": 96}}, tmp_path / "A-s1.pt")
    with pytest.raises(ValueError, match=r"one cap, found \[48, 96\]"):
        shared_cap(tmp_path)
    with pytest.raises(ValueError, match="one cap"):
        shared_cap(tmp_path / "empty")


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--synthetic-earlier-cap", "x"], "shown beside --synthetic-converged"),
        (["--synthetic-converged", "x", "--synthetic-superseded", "y"], "--synthetic-earlier-cap"),
    ],
)
def test_the_world_caches_come_with_the_ones_they_are_read_against(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], arguments: list[str], message: str
) -> None:
    from examples.sail.studies.study import main

    with pytest.raises(SystemExit):
        main(["--eth-ucy", str(tmp_path), *arguments, "--out", str(tmp_path / "docs")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "docs").exists()  # refused before anything is written
