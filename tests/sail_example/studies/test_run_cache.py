"""The run cache's file layout: a finished run is stored under its name, and only then is its
progress file removed."""

from __future__ import annotations

from pathlib import Path

import torch

from examples.sail.studies.run_cache import (
    UNFINISHED,
    progress_path,
    run_file,
    run_of,
    store_run,
)


def test_store_run_saves_the_result_then_removes_only_its_own_progress(tmp_path: Path) -> None:
    for variant, seed in (("F", 3), ("0", 4)):
        progress = progress_path(tmp_path, variant, seed)
        progress.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"epoch": 9}, progress)
    store_run({"fde": torch.tensor([1.5])}, tmp_path, "F", 3)
    assert run_file("F", 3) == "F-s3.pt"
    assert torch.load(tmp_path / "F-s3.pt")["fde"].tolist() == [1.5]
    assert not progress_path(tmp_path, "F", 3).exists()
    assert progress_path(tmp_path, "0", 4).exists()  # another run's progress is kept
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write left no temporary file
    store_run({"fde": torch.tensor([2.0])}, tmp_path, "0", 4)
    assert not (tmp_path / UNFINISHED).exists()  # the emptied progress folder is removed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0-s4.pt", "F-s3.pt"]


def test_store_run_without_a_progress_file(tmp_path: Path) -> None:
    store_run({"fde": torch.tensor([0.5])}, tmp_path / "eth", "Fp", 0)  # a run never cut off
    assert torch.load(tmp_path / "eth" / "Fp-s0.pt")["fde"].tolist() == [0.5]


def test_run_of_reads_back_the_name_run_file_gives() -> None:
    for variant, seed in (("0", 0), ("F", 12), ("Fp", 3), ("A", 1)):
        assert run_of(Path("eth") / run_file(variant, seed)) == (variant, seed)
