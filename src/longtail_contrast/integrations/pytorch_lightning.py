"""The `LongTailObjective` callback for the standalone ``pytorch_lightning`` package.

HiVT and QCNet subclass ``pytorch_lightning.LightningModule``, and a ``pytorch_lightning``
trainer accepts only that package's callbacks; this is the callback of
`longtail_contrast.integrations.lightning` (same hooks, same logging) for it.
``pip install 'longtail-contrast[lightning]'`` installs both packages.
"""

from __future__ import annotations

from ._schedule import LongTailSchedule

try:
    from pytorch_lightning import Callback
except ImportError as error:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "longtail_contrast.integrations.pytorch_lightning needs pytorch_lightning: "
        "pip install 'longtail-contrast[lightning]'"
    ) from error

__all__ = ["LongTailCallback"]


class LongTailCallback(LongTailSchedule, Callback):
    """Momentum updates, EFC's schedule and logging for the module's `LongTailObjective`, as a
    ``pytorch_lightning`` callback.

    Parameters
    ----------
    attribute : str
        The name of the objective on the ``LightningModule`` (``pl_module.objective``).
    prefix : str
        Prefix of the logged names.
    """
