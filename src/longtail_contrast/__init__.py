"""longtail_contrast: long-tail trajectory prediction components from the SAIL paper."""

from .losses import AMCLLoss, FDCLLoss, NegativeQueue
from .momentum import CosineMomentumSchedule, MomentumEncoder

__version__ = "0.1.0"

__all__ = [
    "AMCLLoss",
    "CosineMomentumSchedule",
    "FDCLLoss",
    "MomentumEncoder",
    "NegativeQueue",
    "__version__",
]
