"""The ETH/UCY leave-one-out benchmark: variants, baselines, the cache and the tables it writes."""

from __future__ import annotations

import csv
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from _eth_ucy_cache import fake_cache

from examples.sail.data.prepared import prepare
from examples.sail.data.samples import AgentSamples
from examples.sail.studies import eth_ucy_report as eth_report
from examples.sail.studies import eth_ucy_runs as bench
from examples.sail.studies.run_cache import is_cached, save_result

pytestmark = pytest.mark.slow


def windows(n: int = 40) -> AgentSamples:
    generator = torch.Generator().manual_seed(0)
    velocity = torch.randn(n, 1, 2, generator=generator)
    time = torch.arange(-7, 13).float().view(1, -1, 1)
    turn = torch.zeros(n, 20, 2)
    turn[:, 8:, 1] = 0.05 * torch.arange(1, 13).float() ** 2 * torch.rand(n, 1, generator=generator)
    track = velocity * time + turn
    ones = torch.ones
    return AgentSamples(
        track[:, :8],
        ones(n, 8, dtype=torch.bool),
        track[:, 8:],
        ones(n, 12, dtype=torch.bool),
        torch.zeros(n, 0, 20, 2),
        torch.zeros(n, 0, 20, dtype=torch.bool),
        torch.zeros(n, 2),
        torch.zeros(n),
        0.4,
        tuple(f"w{i}" for i in range(n)),
    )


def test_variants_switch_off_exactly_their_parts() -> None:
    budget = bench.Budget()
    full = bench.variant_config("F", 0, budget)
    assert all(getattr(full, part) for part in ("agta", "adp", "amcl", "efc", "fdcl"))
    assert full.model.use_attribute_heads and full.model.num_modes == 20
    plain = bench.variant_config("0", 0, budget)
    assert not any(getattr(plain, part) for part in ("agta", "adp", "amcl", "efc", "fdcl"))
    assert not plain.model.use_attribute_heads
    for variant, part in zip("ABCDE", ("agta", "adp", "amcl", "efc", "fdcl"), strict=True):
        config = bench.variant_config(variant, 0, budget)
        assert not getattr(config, part)
        assert sum(not getattr(config, p) for p in ("agta", "adp", "amcl", "efc", "fdcl")) == 1
    heads_only = bench.variant_config("H", 0, budget)
    assert heads_only.model.use_attribute_heads
    assert not any(getattr(heads_only, p) for p in ("agta", "adp", "amcl", "efc", "fdcl"))
    assert full.samples_per_epoch == budget.samples_per_epoch and full.epochs == budget.epochs
    # the paper's reading by default; each option variant changes its one option only
    assert (full.fdcl_during_warmup, full.efc_normalize, full.projection_dim) == (
        False,
        False,
        None,
    )
    options = (
        ("Fw", "fdcl_during_warmup", True),
        ("Fn", "efc_normalize", True),
        ("Fp", "projection_dim", 64),
    )
    for variant, field, value in options:
        option = bench.variant_config(variant, 0, budget)
        assert option == replace(full, **{field: value})
    with pytest.raises(ValueError, match="variant must be one of"):
        bench.variant_config("G", 0, budget)


def test_constant_velocity_baselines() -> None:
    data = prepare(windows())
    ade1, fde1 = bench.constant_velocity_errors(data, 1, 0)
    straight = data.samples.history[:, -1:] + (
        data.samples.history[:, -1:] - data.samples.history[:, -2:-1]
    ) * torch.arange(1, 13).view(1, -1, 1)
    expected = torch.linalg.vector_norm(straight - data.samples.future, dim=-1)
    torch.testing.assert_close(ade1, expected.mean(-1).to(ade1.dtype))
    torch.testing.assert_close(fde1, expected[:, -1].to(fde1.dtype))
    ade20, fde20 = bench.constant_velocity_errors(data, 20, 0)
    # the first of the 20 samples is the straight one, so best-of-20 is never worse
    assert (ade20 <= ade1 + 1e-6).all() and (fde20 <= fde1 + 1e-6).all()
    assert (fde20 < fde1 - 1e-3).any()  # and the turning windows gain from the turned samples


def test_truncated_windows_follow_the_constant_velocity_papers_code() -> None:
    tracks = [np.arange(25.0)[:, None].repeat(2, 1), np.zeros((9, 2)), np.ones((10, 2))]
    positions, valid = bench.truncated_windows(tracks)
    # 25 annotations: starts 0..15 (the last one has 8 + 2); 9: none; 10: one
    assert positions.shape == (17, 20, 2) and valid.shape == (17, 12)
    assert valid[:6].all() and valid[:16].sum(1).tolist() == [12] * 6 + list(range(11, 1, -1))
    torch.testing.assert_close(positions[15, :10, 0], torch.arange(15.0, 25.0, dtype=torch.float64))
    assert (positions[15, 10:] == 0).all() and valid[16].sum() == 2


def test_constant_velocity_on_truncated_windows_scores_the_steps_they_have(tmp_path: Path) -> None:
    folder = tmp_path / "hotel" / "test"
    folder.mkdir(parents=True)
    # ped 1 walks straight (no error); ped 2 walks +x for 8 steps, then stops for 2
    rows = [f"{10 * t}\t1\t{0.4 * t}\t1.0" for t in range(12)]
    rows += [f"{10 * t}\t2\t{min(t, 7) * 0.5}\t5.0" for t in range(10)]
    (folder / "tiny.txt").write_text("\n".join(rows) + "\n")
    errors = bench.truncated_protocol_constant_velocity(tmp_path, "hotel")
    # ped 1: three windows, all exact; ped 2: one window, off by 0.5 and 1.0 m
    assert errors["cv1"][0] == pytest.approx(0.75 / 4)
    assert errors["cv1"][1] == pytest.approx(1.0 / 4)
    assert errors["cv20"][1] <= errors["cv1"][1]


def test_the_tables_come_from_the_cache(tmp_path: Path) -> None:
    budget = bench.Budget()
    fake_cache(tmp_path, budget)
    assert is_cached(tmp_path / "eth" / "F-s0.pt", budget)
    assert not is_cached(tmp_path / "eth" / "F-s0.pt", bench.Budget(epochs=3))
    rows = eth_report.collect(tmp_path, ["eth", "hotel"])
    eth_report.write_csv(rows, tmp_path / "report" / "eth_ucy.csv")
    with open(tmp_path / "report" / "eth_ucy.csv") as file:
        read = list(csv.DictReader(file))
    assert list(read[0]) == [
        "scene", "variant", "seed", "ranking", "subset", "minADE", "minFDE", "minADE_1",
        "minFDE_1",
    ]  # fmt: skip
    top1 = {(r["variant"], r["minFDE_1"]) for r in read if r["subset"] == "All"}
    assert ("F", "1.0900") in top1 and ("0", "") in top1 and ("cv20", "") in top1
    assert ("cv1", "49.5000") in top1  # one mode: its best is its most probable
    top = {
        (r["scene"], r["variant"], r["seed"], r["ranking"]): float(r["minFDE"])
        for r in read
        if r["subset"] == "Top 1%"
    }
    assert top[("eth", "F", "0", "cv")] == pytest.approx(5.0)  # sample 99 ranks first
    assert top[("eth", "0", "1", "plain")] == pytest.approx(10.0)
    assert {r["ranking"] for r in read} == {"cv", "plain"}
    assert {r["variant"] for r in read} == {"0", "F", "cv1", "cv20"}
    assert not any(r["variant"].startswith("cv") and r["seed"] != "0" for r in read)
    table = eth_report.markdown_tables(rows, ["eth", "hotel"])
    # All of F: 99 samples at 0.5 + seed and one at 5, so FDE 0.545 and 1.535 for seeds 0, 1
    assert "| F | 0.52±0.35/1.04±0.70 | 0.52±0.35/1.04±0.70 | 0.52±0.35/1.04±0.70 |" in table
    assert "| cv1 | 0.99/49.50 |" in table


def test_the_gain_table_pairs_each_variant_with_variant_0_of_the_same_seed(
    tmp_path: Path,
) -> None:
    fake_cache(tmp_path, bench.Budget())
    rows = eth_report.collect(tmp_path, ["eth", "hotel"])
    table = eth_report.gain_table(rows, ["eth", "hotel"])
    # Top 1 %: 5 against 10 for both seeds; All: 0.545 vs 1.09 and 1.535 vs 2.08
    assert "| F | 2 | -50.0 ± 0.0 | -50.0 ± 0.0 | -38.1 ± 16.8 |" in table
    assert "| A |" not in table  # no runs, no row


def test_the_protocol_table_puts_both_window_rules_side_by_side(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    rows = eth_report.collect(tmp_path, ["eth", "hotel"])
    truncated = {
        "eth": {"cv1": (0.5, 1.0), "cv20": (0.25, 0.5)},
        "hotel": {"cv1": (0.3, 0.6), "cv20": (0.15, 0.3)},
    }
    table = eth_report.protocol_table(rows, truncated)
    assert "| cv1 | 20 steps (this benchmark) | 0.99/49.50 | 0.99/49.50 | 0.99/49.50 |" in table
    assert "| cv1 | 10–20 steps (CV paper's code) | 0.50/1.00 | 0.30/0.60 | 0.40/0.80 |" in table
    assert "| cv20 | 10–20 steps (CV paper's code) | 0.25/0.50 | 0.15/0.30 | 0.20/0.40 |" in table
    report = eth_report.report_markdown(rows, ["eth", "hotel"], truncated)
    for name, part in (("overall", "| F | 0.52±0.35"), ("gains", "| F | 2 |"), ("protocol", table)):
        start = report.index(f"<!-- --8<-- [start:{name}] -->")
        assert start < report.index(part) < report.index(f"<!-- --8<-- [end:{name}] -->")
    assert report.count("[start:") == report.count("[end:") == 5


def test_the_top1_table_shows_the_runs_that_have_most_probable_errors(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    rows = eth_report.collect(tmp_path, ["eth", "hotel"])
    table = eth_report.top1_table(rows, ["eth", "hotel"])
    # F's minFDE_1 is twice its best of 20 (1.09 and 3.07 for seeds 0, 1)
    row = "| F | 1.04±0.70/2.08±1.40 | 1.04±0.70/2.08±1.40 | 1.04±0.70/2.08±1.40 |"
    assert row + " 0.52±0.35/1.04±0.70 |" in table
    assert "| cv1 | 0.99/49.50 |" in table
    assert "| 0 |" not in table and "| cv20 |" not in table


def test_the_tail_plot_is_written(tmp_path: Path) -> None:
    fake_cache(tmp_path, bench.Budget())
    rows = eth_report.collect(tmp_path, ["eth", "hotel"])
    path = eth_report.plot_tails(rows, ["eth", "hotel"], tmp_path / "plots" / "tails.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def write_scene(root: Path, scene: str) -> None:
    """Six pedestrians walking straight or turning for 40 frames, in each split."""
    for split in ("train", "val", "test"):
        folder = root / scene / split
        folder.mkdir(parents=True)
        lines = []
        for person in range(6):
            turn = 0.02 * (person - 2.5)
            for step in range(40):
                heading = turn * step
                x = person + 0.4 * step * np.cos(heading)
                y = 0.5 * person + 0.4 * step * np.sin(heading)
                lines.append(f"{10 * step}\t{person}\t{x:.4f}\t{y:.4f}")
        (folder / f"{split}.txt").write_text("\n".join(lines) + "\n")


def test_the_benchmark_trains_caches_reports_and_resumes(tmp_path: Path) -> None:
    write_scene(tmp_path / "data", "hotel")
    out, report = tmp_path / "runs", tmp_path / "report"
    arguments = [
        *("--root", str(tmp_path / "data"), "--out", str(out), "--scenes", "hotel"),
        *("--epochs", "2", "--samples-per-epoch", "32", "--variants", "0", "F", "H"),
        *("--report", str(report)),
    ]
    bench.main(arguments)
    runs = sorted(path.name for path in (out / "hotel").iterdir())
    assert runs == ["0-s0.pt", "F-s0.pt", "H-s0.pt", "baselines.pt"]
    result = torch.load(out / "hotel" / "F-s0.pt", weights_only=False)
    assert result["fde"].shape == (126,) and torch.isfinite(result["fde"]).all()
    assert result["epoch"] in (1, 2) and result["budget"]["epochs"] == 2
    with open(report / "eth_ucy.csv") as file:
        variants = {row["variant"] for row in csv.DictReader(file)}
    assert variants == {"0", "F", "H", "cv1", "cv20"}
    assert "[start:protocol]" in (report / "eth_ucy_tables.md").read_text()
    written = {path: path.stat().st_mtime_ns for path in (out / "hotel").iterdir()}
    bench.main(arguments)  # everything cached: nothing is trained again
    assert {path: path.stat().st_mtime_ns for path in (out / "hotel").iterdir()} == written


def test_the_converged_budget_takes_the_papers_fractions_of_the_cap() -> None:
    budget = bench.Budget.converged(max_epochs=24, min_epochs=5, patience=3)
    assert budget.samples_per_epoch is None  # an epoch is a pass
    assert (budget.warmup_epochs, budget.recluster_every) == (2, 1)  # 24 * 10/120, 24 * 5/120
    assert (budget.epochs, budget.min_epochs, budget.patience) == (24, 5, 3)
    longer = bench.Budget.converged(max_epochs=120)
    assert (longer.warmup_epochs, longer.recluster_every) == (10, 5)  # the paper's own
    config = bench.variant_config("F", 0, budget)
    assert config.epochs == 24 and config.samples_per_epoch is None  # momentum over the cap


def test_a_run_with_a_patience_stops_and_records_its_curve(tmp_path: Path) -> None:
    data = prepare(windows(64))
    budget = replace(
        bench.Budget(epochs=6, samples_per_epoch=32, warmup_epochs=1, recluster_every=1),
        min_epochs=2,
        patience=1,
    )
    result = bench.train_variant("0", 0, data, data, data, budget)
    curve, trained = result["val_curve"], result["trained_epochs"]
    assert len(curve) == trained and 2 <= trained <= 6
    best = min(range(trained), key=curve.__getitem__) + 1
    assert result["epoch"] == best and result["val_fde"] == curve[best - 1]
    if trained < 6:  # it stopped: past the minimum, one epoch without improvement
        assert trained - best == 1
    else:  # every epoch checked before the cap (2 to 5) was a new best
        assert all(curve[e - 1] < min(curve[: e - 1]) for e in range(2, 6))


def test_runs_cached_before_the_budget_gained_fields_stay_cached(tmp_path: Path) -> None:
    budget = bench.Budget()
    old = {
        key: value for key, value in asdict(budget).items() if key not in ("min_epochs", "patience")
    }
    save_result({"budget": old}, tmp_path / "F-s0.pt")
    assert is_cached(tmp_path / "F-s0.pt", budget)
    assert not is_cached(tmp_path / "F-s0.pt", bench.Budget.converged())
    assert not is_cached(tmp_path / "F-s0.pt", replace(budget, patience=2))
