"""The studies' training loop: keep the epoch of lowest validation minFDE, stop once it has
not improved for a patience, refit the mode scorer on the kept epoch."""

from __future__ import annotations

import copy
import math
import time

from ..data.prepared import Prepared
from ..model.errors import sample_errors
from ..training.trainer import Trainer

__all__ = ["train_keeping_best"]


def train_keeping_best(
    trainer: Trainer,
    val: Prepared,
    *,
    min_epochs: int = 0,
    patience: int | None = None,
    refit_epochs: int,
    label: str = "",
) -> dict[str, object]:
    """Train to ``trainer.config.epochs``, or fewer: once ``min_epochs`` are done, stop when
    the validation minFDE (best of K, which the mode probabilities do not change) has not
    improved for ``patience`` epochs (``None``: never). The model ends at the kept epoch with
    its mode scorer refitted for ``refit_epochs`` passes.

    Returns ``val_fde`` (the kept epoch's), ``val_curve`` (one value per epoch trained),
    ``epoch`` (the kept one) and ``trained_epochs``; each epoch's value is printed.
    """
    start = time.perf_counter()
    best_fde, best_state, best_epoch = math.inf, None, 0
    curve: list[float] = []
    while trainer.epoch < trainer.config.epochs:
        trainer.train_epoch()
        val_fde = float(sample_errors(trainer.model, val)["fde"].mean())
        curve.append(val_fde)
        elapsed = time.perf_counter() - start
        print(
            f"  {label}epoch {trainer.epoch}: validation minFDE {val_fde:.4f} ({elapsed:.0f} s)",
            flush=True,
        )
        if val_fde < best_fde:
            best_fde, best_epoch = val_fde, trainer.epoch
            best_state = copy.deepcopy(trainer.model.state_dict())
        if patience is not None and (
            trainer.epoch >= min_epochs and trainer.epoch - best_epoch >= patience
        ):
            break
    trained = trainer.epoch
    if best_state is not None:
        trainer.model.load_state_dict(best_state)
    trainer.refit_mode_scorer(refit_epochs)
    return {"val_fde": best_fde, "val_curve": curve, "epoch": best_epoch, "trained_epochs": trained}
