"""PyTorch Lightning: a callback that runs a `LongTailObjective`'s schedule.

``pip install 'longtail-contrast[lightning]'``. This module serves ``lightning.pytorch``
(``import lightning``); `longtail_contrast.integrations.pytorch_lightning` holds the same
callback for the standalone ``pytorch_lightning`` package, which HiVT and QCNet use (a trainer
accepts only the callbacks and modules of its own package). The objective is a submodule of the
``LightningModule`` (so its queue, memory bank, labels and momentum copy are in every
checkpoint); the module calls it in ``training_step``; the callback does the rest:

* after every optimiser step, the momentum update at the fractional epoch
  ``current_epoch + (batch_idx + 1) / num_training_batches``;
* after every training epoch, EFC's schedule (`LongTailObjective.on_epoch_end`);
* logging: each loss term of the last call (``longtail/attr``, ``longtail/amcl``, ...), the
  momentum, and after a clustering the ARI with the previous one and the cluster sizes.
"""

from __future__ import annotations

from ._schedule import LongTailSchedule

try:
    from lightning.pytorch import Callback
except ImportError as error:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "longtail_contrast.integrations.lightning needs PyTorch Lightning: "
        "pip install 'longtail-contrast[lightning]'"
    ) from error

__all__ = ["LongTailCallback"]


class LongTailCallback(LongTailSchedule, Callback):
    """Momentum updates, EFC's schedule and logging for the module's `LongTailObjective`, as a
    ``lightning.pytorch`` callback (for a ``pytorch_lightning`` module and trainer, use
    ``longtail_contrast.integrations.pytorch_lightning.LongTailCallback``).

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
