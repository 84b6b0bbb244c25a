"""Seed by seed: each seed's change of `F` against `0`, from both converged caches."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from examples.sail.studies.per_seed import eth_ucy_means, seed_markdown, world_means
from examples.sail.studies.run_cache import run_file, save_result
from examples.sail.studies.study import CONVERGED, study_rows, synthetic_errors, synthetic_subsets

SAMPLES = 300  # the Top 1 % holds 3


def literal_change(ours: list[float], plain: list[float]) -> float:
    """The change of the mean in %, written out."""
    a, b = sum(ours) / len(ours), sum(plain) / len(plain)
    return 100 * (a - b) / b


def fake_world(out: Path) -> dict[tuple[str, int], torch.Tensor]:
    """A world cache: `0` and `F` of seeds 0 and 1 (`F` better on seed 0, worse on 1), `F` of
    seed 2 without a `0`; each with its kept validation minFDE. Returns the test minFDEs."""
    generator = torch.Generator().manual_seed(3)
    cv = torch.rand(SAMPLES, generator=generator, dtype=torch.float64)
    save_result({"labels": ["ordinary"] * SAMPLES, "cv1": (cv / 2, cv)}, out / "baselines.pt")
    fdes = {}
    for variant, seed, val in (("0", 0, 0.5), ("F", 0, 0.4), ("0", 1, 0.5), ("F", 1, 0.6),
                               ("F", 2, 0.3)):  # fmt: skip
        fde = torch.rand(SAMPLES, generator=generator, dtype=torch.float64) + 0.1
        save_result({"ade": fde / 2, "fde": fde, "val_fde": val}, out / run_file(variant, seed))
        fdes[variant, seed] = fde
    return fdes


def test_the_world_gives_every_seeds_change_and_their_mean_is_the_headlines(
    tmp_path: Path,
) -> None:
    fdes = fake_world(tmp_path)
    means = world_means(tmp_path, [0, 1, 2, 3])
    assert set(means["0"]) == {0, 1} and set(means["F"]) == {0, 1, 2}
    top = torch.zeros(SAMPLES, dtype=torch.bool)
    cv = torch.load(tmp_path / "baselines.pt", weights_only=False)["cv1"][1]
    top[cv.argsort(descending=True)[:3]] = True
    for seed in (0, 1):
        fde = fdes["F", seed].tolist()
        assert means["F"][seed]["Test All"] == pytest.approx(sum(fde) / SAMPLES, rel=1e-12)
        hardest = [f for f, t in zip(fde, top.tolist(), strict=True) if t]
        assert means["F"][seed]["Test Top 1% by cv"] == pytest.approx(sum(hardest) / 3, rel=1e-12)
    assert means["F"][1]["Validation All"] == 0.6

    table = seed_markdown({"The world": means})
    lines = table.splitlines()
    assert lines[0] == "**The world**, `0` → `F` of the same seed, minFDE (m) and change"
    assert lines[2] == "| Seed | Validation All | Test All | Test Top 1% by cv |"
    assert lines[4].startswith("| 0 | 0.500 → 0.400 (-20.0 %) | ")
    assert lines[5].startswith("| 1 | 0.500 → 0.600 (+20.0 %) | ")
    assert "| 2 |" not in table  # F alone: not compared
    rows = study_rows(
        "synthetic",
        synthetic_errors(tmp_path, 5, [0, 1, 2]),
        synthetic_subsets(tmp_path, 5),
        budget=CONVERGED,
        resamples=10,
    )
    headline = {(r["ranking"], r["subset"]): r["change_pct"] for r in rows if r["variant"] == "F"}
    mean_row = lines[6].split(" | ")
    assert mean_row[0] == "| Mean change (2 seeds)" and mean_row[1] == "+0.0 %"
    assert mean_row[2] == f"{headline['world', 'All']:+.1f} %"
    assert mean_row[3] == f"{headline['cv', 'Top 1%']:+.1f} % |"
    per_seed = [literal_change(fdes["F", s].tolist(), fdes["0", s].tolist()) for s in (0, 1)]
    assert headline["world", "All"] == pytest.approx(sum(per_seed) / 2, rel=1e-9)


def test_eth_ucy_pools_the_scenes_validation_and_test_windows(tmp_path: Path) -> None:
    scenes = ["eth", "hotel"]
    for index, scene in enumerate(scenes):
        rank = torch.arange(100, dtype=torch.float64) + 100 * index
        save_result({"cv1": (rank / 2, rank)}, tmp_path / scene / "baselines.pt")
        for variant, scale in (("0", 1.0), ("F", 0.5)):
            fde = torch.full((100,), scale * (1 + index))
            val = {"fde": torch.full((50,), 2 * scale), "ade": torch.full((50,), scale)}
            result = {"ade": fde / 2, "fde": fde, "val": val}
            save_result(result, tmp_path / scene / run_file(variant, 0))
    save_result({"fde": torch.ones(100)}, tmp_path / "eth" / run_file("F", 1))  # one scene only
    means = eth_ucy_means(tmp_path, scenes, [0, 1])
    assert set(means["F"]) == {0}
    assert means["0"][0] == {"Validation All": 2.0, "Test All": 1.5, "Test Top 1% by cv": 2.0}
    assert means["F"][0] == {"Validation All": 1.0, "Test All": 0.75, "Test Top 1% by cv": 1.0}
    table = seed_markdown({"ETH/UCY": means})
    assert "| 0 | 2.000 → 1.000 (-50.0 %) | 1.500 → 0.750 (-50.0 %) |" in table
    assert "| Mean change (1 seed) | -50.0 % | -50.0 % | -50.0 % |" in table


def test_a_cache_without_a_compared_seed_says_so(tmp_path: Path) -> None:
    assert world_means(tmp_path, [0]) == {} and eth_ucy_means(tmp_path, ["eth"], [0]) == {}
    assert seed_markdown({"The world": {}}) == "No seed has both variants yet.\n"
    fake_world(tmp_path)
    only_f = {"F": world_means(tmp_path, [2])["F"]}
    assert seed_markdown({"The world": only_f}) == "No seed has both variants yet.\n"
