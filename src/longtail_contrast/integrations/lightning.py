"""PyTorch Lightning: a callback that runs a `LongTailObjective`'s schedule.

``pip install 'longtail-contrast[lightning]'``. The objective is a submodule of the
``LightningModule`` (so its queue, memory bank, labels and momentum copy are in every
checkpoint); the module calls it in ``training_step``; the callback does the rest:

* after every optimiser step, the momentum update at the fractional epoch
  ``current_epoch + (batch_idx + 1) / num_training_batches``;
* after every training epoch, EFC's schedule (`LongTailObjective.on_epoch_end`);
* logging: each loss term of the last call (``longtail/attr``, ``longtail/amcl``, ...), the
  momentum, and after a clustering the ARI with the previous one and the cluster sizes.
"""

from __future__ import annotations

from typing import Any

from ..objective import LongTailObjective

try:
    from lightning.pytorch import Callback, LightningModule, Trainer
except ImportError as error:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "longtail_contrast.integrations.lightning needs PyTorch Lightning: "
        "pip install 'longtail-contrast[lightning]'"
    ) from error

__all__ = ["LongTailCallback"]


class LongTailCallback(Callback):
    """Momentum updates, EFC's schedule and logging for the module's `LongTailObjective`.

    Parameters
    ----------
    attribute : str
        The name of the objective on the ``LightningModule`` (``pl_module.objective``).
    prefix : str
        Prefix of the logged names.

    Examples
    --------
    >>> trainer = Trainer(max_epochs=120, callbacks=[LongTailCallback()])  # doctest: +SKIP
    """

    def __init__(self, attribute: str = "objective", prefix: str = "longtail/") -> None:
        super().__init__()
        self.attribute = attribute
        self.prefix = prefix

    def objective(self, pl_module: LightningModule) -> LongTailObjective:
        objective = getattr(pl_module, self.attribute, None)
        if not isinstance(objective, LongTailObjective):
            raise TypeError(
                f"{type(pl_module).__name__}.{self.attribute} must be a LongTailObjective, "
                f"got {type(objective).__name__}"
            )
        return objective

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        objective = self.objective(pl_module)
        steps = max(int(trainer.num_training_batches), 1)
        momentum = objective.step(trainer.current_epoch + (batch_idx + 1) / steps)
        logged = {f"{self.prefix}{name}": value for name, value in objective.last_terms.items()}
        logged[f"{self.prefix}momentum"] = momentum
        pl_module.log_dict(logged, on_step=True, on_epoch=True, batch_size=1)

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        objective = self.objective(pl_module)
        if not objective.on_epoch_end(trainer.current_epoch + 1):
            return
        logged = {
            f"{self.prefix}cluster_size_{cluster}": float(size)
            for cluster, size in enumerate(objective.efc.cluster_sizes.tolist())
        }
        if objective.efc.stability:
            logged[f"{self.prefix}ari"] = objective.efc.stability[-1]
        pl_module.log_dict(logged, on_epoch=True)
