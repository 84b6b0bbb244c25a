"""The studies' training loop, resumed: a run cut off part-way ends as one that never stopped."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from test_eth_ucy_benchmark import windows

from examples.sail.data.prepared import Prepared, prepare
from examples.sail.studies import eth_ucy_runs as bench
from examples.sail.studies.stopping import train_keeping_best
from examples.sail.training.trainer import Trainer

pytestmark = pytest.mark.slow

# the full variant: AGTA, EFC re-clustering, the AMCL queue and momentum encoder all resume
BUDGET = bench.Budget(epochs=5, samples_per_epoch=32, warmup_epochs=1, recluster_every=1)
STOPPING = {"min_epochs": 2, "patience": 2, "refit_epochs": 1}


class CutoffError(Exception):
    """The process dying part-way."""


@pytest.fixture(scope="module")
def data() -> Prepared:
    return prepare(windows(48))


def fresh_trainer(data: Prepared, *, seed: int = 0) -> Trainer:
    return Trainer(bench.variant_config("F", seed, BUDGET), data)


def cut_off_after(trainer: Trainer, epochs: int) -> None:
    """Let ``trainer`` train ``epochs`` more epochs; the next one raises `CutoffError`."""
    train_epoch: Callable[[], dict[str, float]] = trainer.train_epoch
    calls = [0]

    def limited() -> dict[str, float]:
        if calls[0] == epochs:
            raise CutoffError
        calls[0] += 1
        return train_epoch()

    trainer.train_epoch = limited  # type: ignore[method-assign]


def finish(trainer: Trainer, data: Prepared, progress: Path | None) -> dict[str, object]:
    return train_keeping_best(trainer, data, progress=progress, **STOPPING)


def cut_off_run(
    data: Prepared, progress: Path, epochs: int, *, seed: int = 0, **stopping: int | None
) -> None:
    """A run of ``seed`` (the `STOPPING` rule, with ``stopping``'s changes) cut off after
    ``epochs`` epochs, leaving its progress file."""
    trainer = fresh_trainer(data, seed=seed)
    cut_off_after(trainer, epochs)
    with pytest.raises(CutoffError):
        train_keeping_best(trainer, data, progress=progress, **{**STOPPING, **stopping})


def assert_same_run(resumed: dict[str, object], whole: dict[str, object]) -> None:
    for key in ("val_fde", "val_curve", "epoch", "trained_epochs"):
        assert resumed[key] == whole[key], key


def assert_same_weights(first: Trainer, second: Trainer) -> None:
    for (name, a), b in zip(
        first.model.state_dict().items(), second.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), name


@pytest.fixture(scope="module")
def whole(data: Prepared) -> tuple[Trainer, dict[str, object]]:
    """The run that never stopped, without a progress file."""
    trainer = fresh_trainer(data)
    return trainer, finish(trainer, data, None)


@pytest.mark.parametrize("cut_after", [1, 3])
def test_a_run_cut_off_part_way_goes_on_to_the_same_result(
    data: Prepared, whole: tuple[Trainer, dict[str, object]], tmp_path: Path, cut_after: int
) -> None:
    whole_trainer, whole_result = whole
    assert whole_result["trained_epochs"] > 3  # the cut falls before the run's end
    progress = tmp_path / ".unfinished" / "F-s0.pt"
    cut_off_run(data, progress, cut_after)
    assert progress.exists()
    trainer = fresh_trainer(data)
    resumed = finish(trainer, data, progress)
    assert resumed["resumed_from_epoch"] == cut_after
    assert resumed["seconds_before_resume"] > 0
    assert whole_result["resumed_from_epoch"] == 0
    assert_same_run(resumed, whole_result)
    assert_same_weights(trainer, whole_trainer)  # the kept epoch, its mode scorer refitted
    assert trainer.objective.efc.cluster_epochs.tolist() == (
        whole_trainer.objective.efc.cluster_epochs.tolist()
    )


def test_a_run_cut_off_after_its_last_epoch_trains_no_further(
    data: Prepared, whole: tuple[Trainer, dict[str, object]], tmp_path: Path
) -> None:
    whole_trainer, whole_result = whole
    progress = tmp_path / "F-s0.pt"
    first = fresh_trainer(data)

    def refit_cut_off(epochs: int | None = None) -> float:
        raise CutoffError

    first.refit_mode_scorer = refit_cut_off  # type: ignore[method-assign]
    with pytest.raises(CutoffError):  # every epoch done and saved, the refit not
        finish(first, data, progress)
    trainer = fresh_trainer(data)
    cut_off_after(trainer, 0)  # a further epoch would raise
    resumed = finish(trainer, data, progress)
    assert resumed["resumed_from_epoch"] == whole_result["trained_epochs"]
    assert_same_run(resumed, whole_result)
    assert_same_weights(trainer, whole_trainer)


def test_a_progress_file_of_another_run_is_set_aside_and_the_run_starts_again(
    data: Prepared, tmp_path: Path
) -> None:
    progress = tmp_path / "F-s0.pt"
    cut_off_run(data, progress, 1, seed=1)
    saved = progress.read_bytes()
    trainer = fresh_trainer(data)
    cut_off_after(trainer, 1)
    with pytest.raises(CutoffError):
        finish(trainer, data, progress)
    assert progress.with_name("F-s0.pt.stale").read_bytes() == saved
    assert torch.load(progress, weights_only=False)["config"]["seed"] == 0


def test_a_longer_patience_goes_on_from_a_shorter_ones_file(data: Prepared, tmp_path: Path) -> None:
    longer = {**STOPPING, "patience": 4}
    whole_trainer = fresh_trainer(data)
    whole = train_keeping_best(whole_trainer, data, **longer)
    progress = tmp_path / "F-s0.pt"
    cut_off_run(data, progress, 2)  # patience 2 cannot have stopped it before its second epoch
    trainer = fresh_trainer(data)
    resumed = train_keeping_best(trainer, data, progress=progress, **longer)
    assert resumed["resumed_from_epoch"] == 2
    assert_same_run(resumed, whole)
    assert_same_weights(trainer, whole_trainer)


def test_a_file_the_rule_would_have_stopped_earlier_is_set_aside(
    data: Prepared, tmp_path: Path
) -> None:
    progress = tmp_path / "F-s0.pt"
    cut_off_run(data, progress, 3, patience=None)
    saved = torch.load(progress, weights_only=False)
    saved["curve"] = [1.0, 2.0, 3.0]  # had validation risen so, patience 1 stops after epoch 2
    torch.save(saved, progress)
    trainer = fresh_trainer(data)
    cut_off_after(trainer, 0)
    with pytest.raises(CutoffError):  # not resumed: it trains from the first epoch
        train_keeping_best(trainer, data, progress=progress, **{**STOPPING, "patience": 1})
    assert progress.with_name("F-s0.pt.stale").exists()
    assert trainer.epoch == 0


@pytest.mark.parametrize(
    ("curve", "min_epochs", "patience", "stops"),
    [
        ([3.0, 2.0, 1.0], 0, 1, False),  # improving throughout
        ([1.0, 2.0, 3.0], 0, 1, True),  # no new best after epoch 1: stops after epoch 2
        ([1.0, 2.0], 0, 1, False),  # it stops after the file's last epoch, not before
        ([1.0, 2.0, 3.0, 4.0], 3, 1, True),  # after epoch 3, once past the minimum
        ([1.0, 2.0, 3.0], 3, 1, False),  # the minimum holds it to the file's last epoch
        ([1.0, 2.0, 3.0, 4.0], 0, None, False),  # no patience: never
    ],
)
def test_which_saved_curves_a_rule_would_have_stopped_before_their_end(
    curve: list[float], min_epochs: int, patience: int | None, stops: bool
) -> None:
    from examples.sail.studies.stopping import _stops_before_the_end

    assert _stops_before_the_end(curve, min_epochs=min_epochs, patience=patience) is stops


def test_resuming_into_a_trainer_that_has_trained_raises_and_keeps_the_file(
    data: Prepared, tmp_path: Path
) -> None:
    progress = tmp_path / "F-s0.pt"
    cut_off_run(data, progress, 1)
    saved = progress.read_bytes()
    trainer = fresh_trainer(data)
    trainer.train_epoch()
    with pytest.raises(ValueError, match="needs a fresh trainer"):
        finish(trainer, data, progress)
    assert progress.read_bytes() == saved and trainer.epoch == 1
