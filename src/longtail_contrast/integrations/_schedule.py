"""The schedule a Lightning callback runs for a `LongTailObjective` (momentum updates after
every optimiser step, EFC after every epoch, logging), independent of the Lightning package."""

from __future__ import annotations

from typing import Any

from torch import Tensor

from ..objective import LongTailObjective

__all__ = ["LongTailSchedule"]


class LongTailSchedule:
    """Momentum updates, EFC's schedule and logging for the module's `LongTailObjective`: the
    hooks of ``LongTailCallback``, whichever Lightning package's ``Callback`` it subclasses.

    Parameters
    ----------
    attribute : str
        The name of the objective on the ``LightningModule`` (``pl_module.objective``).
    prefix : str
        Prefix of the logged names.
    """

    def __init__(self, attribute: str = "objective", prefix: str = "longtail/") -> None:
        super().__init__()
        self.attribute = attribute
        self.prefix = prefix

    def objective(self, pl_module: Any) -> LongTailObjective:
        objective = getattr(pl_module, self.attribute, None)
        if not isinstance(objective, LongTailObjective):
            raise TypeError(
                f"{type(pl_module).__name__}.{self.attribute} must be a LongTailObjective, "
                f"got {type(objective).__name__}"
            )
        return objective

    def on_train_batch_end(
        self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        objective = self.objective(pl_module)
        steps = max(int(trainer.num_training_batches), 1)
        momentum = objective.step(trainer.current_epoch + (batch_idx + 1) / steps)
        logged: dict[str, Tensor | float] = {
            f"{self.prefix}{name}": value for name, value in objective.last_terms.items()
        }
        logged[f"{self.prefix}momentum"] = momentum
        pl_module.log_dict(logged, on_step=True, on_epoch=True, batch_size=1)

    def on_train_epoch_end(self, trainer: Any, pl_module: Any) -> None:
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
