"""The Table 8 ablation against full SAIL on the generated world's cache: rows and table."""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from examples.sail.studies.ablation import ablation_markdown, ablation_rows, write_ablation
from examples.sail.studies.run_cache import save_result

LABELS = ["ordinary"] * 180 + ["hard_brake"] * 12 + ["near_miss"] * 8


def fake_world(out: Path, runs: dict[str, dict[int, torch.Tensor]]) -> None:
    """A generated world's cache: its baselines (labels, constant velocity) and ``runs``,
    variant → seed → ``(N,)`` minFDE (minADE its half)."""
    generator = torch.Generator().manual_seed(0)
    cv = torch.rand(len(LABELS), generator=generator) + 0.5
    save_result({"labels": LABELS, "cv1": (cv / 2, cv)}, out / "baselines.pt")
    for variant, seeds in runs.items():
        for seed, fde in seeds.items():
            save_result({"ade": fde / 2, "fde": fde}, out / f"{variant}-s{seed}.pt")


def literal_change(ours: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor) -> float:
    """The change of the subset's mean minFDE in %, one seed, written out."""
    a = sum(float(x) for x, m in zip(ours, mask, strict=True) if m)
    b = sum(float(x) for x, m in zip(reference, mask, strict=True) if m)
    return 100 * (a - b) / b


def test_each_ablation_is_compared_with_full_sail_of_its_seeds(tmp_path: Path) -> None:
    generator = torch.Generator().manual_seed(1)
    full = {s: torch.rand(len(LABELS), generator=generator) + 0.2 for s in (0, 1, 2)}
    brakes = torch.tensor([label == "hard_brake" for label in LABELS])
    noisy = full[0] * (1 + 0.3 * torch.rand(len(LABELS), generator=generator))
    fake_world(
        tmp_path,
        {
            "F": full,
            "A": {s: 1.1 * full[s] for s in (0, 1)},  # 10 % worse everywhere, two seeds
            "B": {0: noisy},  # one seed shared with F
            "D": {s: 0.8 * full[s] for s in (0, 1)},  # 20 % better everywhere
            "E": {s: torch.where(brakes, 2 * full[s], full[s]) for s in (0, 1)},
            "C": {3: full[0]},  # no seed of F: not compared
            "0": {0: full[0]},  # not an ablation: not read
        },
    )
    rows = ablation_rows(tmp_path, heldout_seed=5, seeds=[0, 1, 2, 3], resamples=200)
    assert {r["variant"] for r in rows} == {"F", "A", "B", "D", "E"}
    assert all(r["reference"] == "F" and r["budget"] == "converged" for r in rows)
    cell = {(r["variant"], r["ranking"], r["subset"]): r for r in rows}
    assert {r["ranking"] for r in rows} == {"world", "cv"}  # no held-out variant 0 cached
    assert cell["F", "world", "All"]["change_pct"] == 0.0
    # F is read over the seeds its ablations ran on (0 and 1), not over its own seed 2 too
    f_all = cell["F", "world", "All"]
    assert f_all["n_seeds"] == 2
    assert abs(f_all["minFDE"] - (float(full[0].mean()) + float(full[1].mean())) / 2) < 1e-6
    for subset in ("hard_brake", "near_miss", "Rest", "All"):
        a = cell["A", "world", subset]
        assert abs(a["change_pct"] - 10.0) < 1e-4 and a["n_seeds"] == 2
        assert abs(a["ci_low_pct"] - 10.0) < 1e-4 and abs(a["ci_high_pct"] - 10.0) < 1e-4
    assert abs(cell["E", "world", "hard_brake"]["change_pct"] - 100.0) < 1e-4
    assert abs(cell["E", "world", "near_miss"]["change_pct"]) < 1e-4
    b = cell["B", "world", "near_miss"]
    near = torch.tensor([label == "near_miss" for label in LABELS])
    assert b["n_seeds"] == 1 and b["n_samples"] == 8
    assert abs(b["change_pct"] - literal_change(noisy, full[0], near)) < 1e-4
    assert b["ci_low_pct"] <= b["change_pct"] <= b["ci_high_pct"]

    table = ablation_markdown(rows)
    header = table.splitlines()[0]
    assert header == (
        "| Variant | Removed | Seeds | hard_brake (12) | near_miss (8) | Top 1% by `cv` (2) "
        "| All (200) |"
    )
    assert "| `F` | nothing | 2 | " in table
    a_row = "| `A` | AGTA (a random augmentation instead) | 2 | **+10.0 % [+10.0, +10.0]** |"
    assert a_row in table
    assert "| `E` | FDCL | 2 | **+100.0 % [+100.0, +100.0]** | +0.0 % [+0.0, +0.0] |" in table
    d_row = "| `D` | EFC (clusters fixed after the warm-up) | 2 | *-20.0 % [-20.0, -20.0]* |"
    assert d_row in table  # the removed part raised the error: in italics
    assert table.index("| `A`") < table.index("| `B`") < table.index("| `D`") < table.index("| `E`")
    written = write_ablation(rows, tmp_path / "docs")
    with open(written[0], newline="") as file:
        saved = list(csv.DictReader(file))
    assert len(saved) == len(rows) and saved[0]["reference"] == "F"
    assert written[1].read_text() == table and table.endswith("](study_ablation.png)\n")
    assert [p.name for p in written] == [
        "study_ablation.csv", "study_ablation.md", "study_ablation.png"
    ]  # fmt: skip
    assert written[2].stat().st_size > 0
    # the runs of an earlier cap: their own budget in the rows, their own files
    earlier = ablation_rows(
        tmp_path, heldout_seed=5, seeds=[0, 1, 2, 3], budget="cap_48", resamples=200
    )
    assert {r["budget"] for r in earlier} == {"cap_48"} and len(earlier) == len(rows)
    named = write_ablation(earlier, tmp_path / "docs", name="study_ablation_cap_48")
    assert [p.name for p in named] == [
        "study_ablation_cap_48.csv", "study_ablation_cap_48.md", "study_ablation_cap_48.png"
    ]  # fmt: skip
    assert named[1].read_text().endswith("](study_ablation_cap_48.png)\n")
    assert written[1].read_text() == table  # the converged budget's files are left as they were


def test_without_runs_there_is_no_ablation_table(tmp_path: Path) -> None:
    assert ablation_rows(tmp_path, heldout_seed=5, seeds=[0]) == []  # no baselines yet
    fake_world(tmp_path, {"F": {0: torch.ones(len(LABELS))}})
    assert ablation_rows(tmp_path, heldout_seed=5, seeds=[0]) == []  # F alone
    assert ablation_markdown([]) == "No ablation run is cached yet.\n"
    stale = tmp_path / "docs" / "study_ablation.png"
    stale.parent.mkdir()
    stale.write_bytes(b"the plot of runs no longer cached")
    written = write_ablation([], tmp_path / "docs")
    assert [p.name for p in written] == ["study_ablation.csv", "study_ablation.md"]  # no plot
    assert not stale.exists()  # nor the one of earlier runs
