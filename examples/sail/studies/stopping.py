"""The studies' training loop: keep the epoch of lowest validation minFDE, stop once it has
not improved for a patience, refit the mode scorer on the kept epoch. With a progress file,
a run that was stopped part-way (a killed process, a machine handed back) goes on from its
last finished epoch, to the same result as one that never stopped."""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, NamedTuple

import torch

from ..data.prepared import Prepared
from ..model.errors import sample_errors
from ..training.trainer import Trainer
from .run_cache import save_result

__all__ = ["StoppingPoint", "ends_alike", "stopping_point", "train_keeping_best"]


def train_keeping_best(
    trainer: Trainer,
    val: Prepared,
    *,
    min_epochs: int = 0,
    patience: int | None = None,
    refit_epochs: int,
    label: str = "",
    progress: Path | None = None,
) -> dict[str, object]:
    """Train to ``trainer.config.epochs``, or fewer: once ``min_epochs`` are done, stop when
    the validation minFDE (best of K, which the mode probabilities do not change) has not
    improved for ``patience`` epochs (``None``: never). The model ends at the kept epoch with
    its mode scorer refitted for ``refit_epochs`` passes.

    ``progress`` (a path, or ``None``): after every epoch the whole loop's state (the
    trainer's, the kept epoch's weights, the curve) is written there atomically, and a
    ``trainer`` fresh from its constructor goes on from that file's epoch. Training does not
    depend on the stopping rule, so a file written under another rule is resumed as long as
    this rule would not have stopped before the file's epoch (a longer patience goes on where
    a shorter one left off); a file of another configuration, or one this rule would have
    stopped earlier, is set aside and the run starts again. The caller deletes the file once
    the run's result is saved.

    Returns ``val_fde`` (the kept epoch's), ``val_curve`` (one value per epoch trained),
    ``epoch`` (the kept one), ``trained_epochs``, ``resumed_from_epoch`` (0: not resumed)
    and ``seconds_before_resume`` (the loop's time in the processes before this one); each
    epoch's value is printed.
    """
    rule = {"min_epochs": min_epochs, "patience": patience}
    best_fde, best_state, best_epoch = math.inf, None, 0
    curve: list[float] = []
    earlier = 0.0
    saved = _readable_progress(progress, asdict(trainer.config), rule, trainer.epoch)
    if saved is not None:
        trainer.load_state_dict(saved["trainer"])
        best_fde, best_state, best_epoch = saved["best_fde"], saved["best_state"], saved["best"]
        curve, earlier = list(saved["curve"]), saved["seconds"]
        print(f"  {label}resumed after epoch {trainer.epoch}", flush=True)
    resumed_from = trainer.epoch
    start = time.perf_counter()
    while trainer.epoch < trainer.config.epochs and not _patience_ran_out(
        trainer.epoch, best_epoch, min_epochs=min_epochs, patience=patience
    ):
        trainer.train_epoch()
        val_fde = float(sample_errors(trainer.model, val)["fde"].mean())
        curve.append(val_fde)
        elapsed = earlier + time.perf_counter() - start
        print(
            f"  {label}epoch {trainer.epoch}: validation minFDE {val_fde:.4f} ({elapsed:.0f} s)",
            flush=True,
        )
        if val_fde < best_fde:
            best_fde, best_epoch = val_fde, trainer.epoch
            best_state = copy.deepcopy(trainer.model.state_dict())
        if progress is not None:
            state = {"best_fde": best_fde, "best_state": best_state, "best": best_epoch}
            state |= {"curve": curve, "seconds": elapsed, "trainer": trainer.state_dict()}
            save_result({"config": asdict(trainer.config), **rule, **state}, progress)
    trained = trainer.epoch
    if best_state is not None:
        trainer.model.load_state_dict(best_state)
    trainer.refit_mode_scorer(refit_epochs)
    return {
        "val_fde": best_fde,
        "val_curve": curve,
        "epoch": best_epoch,
        "trained_epochs": trained,
        "resumed_from_epoch": resumed_from,
        "seconds_before_resume": earlier,
    }


def _patience_ran_out(
    epoch: int, best_epoch: int, *, min_epochs: int, patience: int | None
) -> bool:
    """Whether to stop after ``epoch`` (never before the first): past ``min_epochs`` with no
    new best for ``patience`` epochs. Checked before each epoch, so a resumed run whose last
    saved epoch ended it trains no further."""
    return (
        patience is not None
        and epoch > 0
        and epoch >= min_epochs
        and epoch - best_epoch >= patience
    )


def _readable_progress(
    progress: Path | None, config: dict[str, Any], rule: dict[str, Any], epoch: int
) -> dict[str, Any] | None:
    """The progress file's state when it is of this run (same training configuration) and
    ``rule`` (``min_epochs``, ``patience``) would have trained every epoch it holds; ``None``
    when there is nothing to resume. A file that is not of this run is renamed aside
    (``*.stale``) rather than deleted."""
    if progress is None or not progress.exists():
        return None
    if epoch != 0:
        raise ValueError(f"resuming from {progress} needs a fresh trainer (it is at epoch {epoch})")
    saved = torch.load(progress, weights_only=False)
    if saved.get("config") == config and not _stops_before_the_end(saved["curve"], **rule):
        return saved
    progress.replace(progress.with_name(progress.name + ".stale"))
    print(f"  {progress} is of another run: set aside, starting again", flush=True)
    return None


class StoppingPoint(NamedTuple):
    """Where a rule ends a run: the epochs it trains, the epoch it keeps and that epoch's
    validation minFDE (the names of `train_keeping_best`'s result)."""

    trained_epochs: int
    epoch: int
    val_fde: float


def stopping_point(curve: list[float], *, min_epochs: int, patience: int | None) -> StoppingPoint:
    """What `train_keeping_best` with this rule does on a run whose validation minFDE of
    epochs 1, 2, ... is ``curve`` (non-empty), as far as the curve goes: training does not
    depend on the rule, so a curve trained under a longer patience tells where a shorter one
    stops and what it keeps."""
    if not curve:
        raise ValueError("stopping_point needs a curve of at least one epoch")
    best_fde, best_epoch = math.inf, 0
    for epoch, val_fde in enumerate(curve, start=1):
        if val_fde < best_fde:
            best_fde, best_epoch = val_fde, epoch
        if _patience_ran_out(epoch, best_epoch, min_epochs=min_epochs, patience=patience):
            return StoppingPoint(epoch, best_epoch, best_fde)
    return StoppingPoint(len(curve), best_epoch, best_fde)


def ends_alike(
    result: dict[str, Any], *, epochs: int, min_epochs: int, patience: int | None
) -> bool:
    """Whether a finished run (``result`` of `train_keeping_best`, with its ``val_curve``)
    ends as a run of the rule ``min_epochs``, ``patience`` with a cap of ``epochs`` would:
    the rule stops where the run stopped (or neither stops before the cap) and keeps the same
    epoch. Training does not depend on the rule, so such a run is that rule's run too."""
    curve = list(result.get("val_curve", []))
    if not curve or len(curve) != result["trained_epochs"]:
        return False
    point = stopping_point(curve, min_epochs=min_epochs, patience=patience)
    stopped = _patience_ran_out(
        point.trained_epochs, point.epoch, min_epochs=min_epochs, patience=patience
    )
    return (
        point.trained_epochs == len(curve)
        and point.epoch == result["epoch"]
        and (stopped or len(curve) == epochs)
    )


def _stops_before_the_end(curve: list[float], *, min_epochs: int, patience: int | None) -> bool:
    """Whether the rule would have stopped after an epoch before the last of ``curve``."""
    if not curve:
        return False
    point = stopping_point(curve, min_epochs=min_epochs, patience=patience)
    return point.trained_epochs < len(curve)
