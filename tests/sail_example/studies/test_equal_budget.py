"""The equal-budget comparison of two sets of cached ETH/UCY runs."""

from __future__ import annotations

import statistics
from pathlib import Path

import torch

from examples.sail.data.eth_ucy import SCENES
from examples.sail.studies.equal_budget import equal_budget_markdown, main

EPOCHS = 8


def _write(folder: Path, variant: str, seed: int, scene: int, offset: float) -> None:
    generator = torch.Generator().manual_seed(seed * 10 + scene)
    errors = torch.rand(4, 30, generator=generator) + offset
    result = {
        "ade": errors[0],
        "fde": errors[1],
        "ade1": errors[2],
        "fde1": errors[3],
        "val_fde": 0.4 + 0.01 * seed + offset,
        "epoch": EPOCHS if seed % 2 else EPOCHS - 3,
        "budget": {"epochs": EPOCHS},
    }
    (folder / SCENES[scene]).mkdir(parents=True, exist_ok=True)
    torch.save(result, folder / SCENES[scene] / f"{variant}-s{seed}.pt")


def test_the_table_is_the_mean_and_range_of_the_seeds_averages(tmp_path: Path, capsys) -> None:
    before, after = tmp_path / "before", tmp_path / "after"
    for seed in range(3):
        for scene in range(len(SCENES)):
            _write(before, "F", seed, scene, 0.0)
            _write(after, "F", seed, scene, 0.5)
    _write(after, "F", 3, 0, 0.5)  # a seed not cached for every scene is left out
    table = equal_budget_markdown(before, after, ("F", "0"))
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    assert len(rows) == 2  # variant 0 has no runs: no rows
    for line, folder in zip(rows, (before, after), strict=True):
        averages = []
        for seed in range(3):
            runs = [torch.load(folder / s / f"F-s{seed}.pt", weights_only=False) for s in SCENES]
            averages.append(statistics.mean(float(run["fde"].mean()) for run in runs))
        expected = f"{statistics.mean(averages):.3f} [{min(averages):.3f}, {max(averages):.3f}]"
        cells = [cell.strip() for cell in line.split("|")]
        assert cells[2] == f"{len(SCENES)} × 3"
        assert cells[4] == expected
        assert cells[-2] == f"{len(SCENES)}/{3 * len(SCENES)}"  # seed 1 kept its last epoch
    main([str(before), str(after), "--variants", "F"])
    assert capsys.readouterr().out.split("\n", 1)[1].rsplit("<!--", 1)[0] == table
