"""The controlled study on the generated world: labels by construction, cached runs, rows."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from examples.sail.studies.synthetic import label_subsets

pytestmark = pytest.mark.slow

TINY = {"vehicles_per_scene": 6}


def test_label_subsets_are_the_behaviours_present_rest_and_all() -> None:
    subsets = label_subsets(["ordinary", "hard_brake", "near_miss", "ordinary", "hard_brake"])
    assert list(subsets) == ["hard_brake", "near_miss", "Rest", "All"]  # no lane change here
    assert subsets["hard_brake"].tolist() == [False, True, False, False, True]
    assert subsets["Rest"].tolist() == [True, False, False, True, False]
    assert bool(subsets["All"].all())


def test_runs_are_cached_with_labels_and_read_as_study_rows(tmp_path: Path) -> None:
    pytest.importorskip("nuscenes")
    from examples.sail.data.traffic_world import BEHAVIOURS, WorldOptions
    from examples.sail.studies.study import COLUMNS, synthetic_rows
    from examples.sail.studies.synthetic import SyntheticBudget, run, world_labels

    budget = SyntheticBudget(
        scene_seconds=10.0, world_seed=1, epochs=2, samples_per_epoch=64, warmup_epochs=1
    )
    out = tmp_path / "results"
    run(tmp_path / "db", out, ["0", "F"], [0], budget, world_options=TINY)
    baselines = torch.load(out / "baselines.pt", weights_only=False)
    n = len(baselines["tokens"])
    labels = world_labels(1, WorldOptions.from_kwargs(scene_seconds=10.0, **TINY))
    assert baselines["labels"] == [labels[t] for t in baselines["tokens"]]
    assert set(baselines["labels"]) <= set(BEHAVIOURS)
    for variant in ("0", "F"):
        result = torch.load(out / f"{variant}-s0.pt", weights_only=False)
        assert result["fde"].shape == (n,) and torch.isfinite(result["fde"]).all()
        assert len(result["log"]) == 2 and "cls_refit" in result["log"][-1]
    stamp = (out / "F-s0.pt").stat().st_mtime_ns
    run(tmp_path / "db", out, ["0", "F"], [0], budget, world_options=TINY)
    assert (out / "F-s0.pt").stat().st_mtime_ns == stamp  # cached: nothing trained again
    rows = synthetic_rows(out, heldout_seed=5, seeds=[0])
    assert {r["ranking"] for r in rows} == {"world", "cv"}  # no held-out variant 0 yet
    assert all(set(r) == set(COLUMNS) and r["dataset"] == "synthetic" for r in rows)
    everything = next(
        r for r in rows if (r["variant"], r["ranking"], r["subset"]) == ("F", "cv", "All")
    )
    assert everything["n_samples"] == n and everything["n_seeds"] == 1


def test_converged_runs_stop_on_a_validation_world_generated_apart(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("nuscenes")
    from dataclasses import replace

    from examples.sail.studies.run_cache import UNFINISHED
    from examples.sail.studies.synthetic import SyntheticBudget, run
    from examples.sail.training.trainer import Trainer

    converged = SyntheticBudget.converged()
    assert converged.val_world_seed not in (None, converged.world_seed)
    assert converged.samples_per_epoch is None and converged.patience == converged.epochs == 96
    assert SyntheticBudget.converged(max_epochs=24).patience == 24  # every pass of any cap
    budget = replace(
        converged, scene_seconds=10.0, epochs=3, min_epochs=1, patience=1, warmup_epochs=1
    )
    out = tmp_path / "results"
    train_epoch = Trainer.train_epoch

    def cut_off_after_the_first(self: Trainer) -> dict[str, float]:
        if self.epoch == 1:
            raise KeyboardInterrupt
        return train_epoch(self)

    with monkeypatch.context() as patch:
        patch.setattr(Trainer, "train_epoch", cut_off_after_the_first)
        with pytest.raises(KeyboardInterrupt):
            run(tmp_path / "db", out, ["0"], [0], budget, world_options=TINY)
    assert (out / UNFINISHED / "0-s0.pt").exists() and not (out / "0-s0.pt").exists()
    run(tmp_path / "db", out, ["0"], [0], budget, world_options=TINY)
    assert (tmp_path / "db-val1").is_dir()  # the validation world, apart from the test one
    assert not (out / UNFINISHED).exists()  # the finished run's progress file is gone
    result = torch.load(out / "0-s0.pt", weights_only=False)
    assert result["resumed_from_epoch"] == 1
    curve = result["val_curve"]
    assert len(curve) == result["trained_epochs"] <= 3
    assert result["epoch"] == min(range(len(curve)), key=curve.__getitem__) + 1
    assert "cls_refit" not in result["log"][-1]  # refitted on the kept epoch instead
    with pytest.raises(ValueError, match="val_world_seed must differ"):
        run(tmp_path / "db2", out / "x", ["0"], [0], replace(budget, val_world_seed=0))


def test_the_command_line_sets_the_converged_patience(monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    from examples.sail.studies import synthetic

    budgets: list[synthetic.SyntheticBudget] = []
    monkeypatch.setattr(synthetic, "run", lambda *args: budgets.append(args[-1]))
    synthetic.main(["--converged"])
    synthetic.main(["--converged", "--patience", "6"])
    assert budgets == [
        synthetic.SyntheticBudget.converged(),
        replace(synthetic.SyntheticBudget.converged(), patience=6),
    ]
    assert budgets[0].patience == 96  # every pass by default
    for wrong in (["--patience", "6"], ["--converged", "--patience", "0"]):
        with pytest.raises(SystemExit):
            synthetic.main(wrong)
    assert len(budgets) == 2  # a refused command runs nothing
