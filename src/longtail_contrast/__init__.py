"""longtail_contrast: long-tail trajectory prediction components from the SAIL paper."""

from . import attributes, distributed
from .clustering import EvolvingFeatureClustering
from .heads import AttributeHeads, AttributeOutput, attribute_loss
from .losses import AMCLLoss, FDCLLoss, NegativeQueue
from .momentum import CosineMomentumSchedule, MomentumEncoder
from .samplers import PseudoLabelBalancedSampler

__version__ = "0.1.0"

__all__ = [
    "AMCLLoss",
    "AttributeHeads",
    "AttributeOutput",
    "CosineMomentumSchedule",
    "EvolvingFeatureClustering",
    "FDCLLoss",
    "MomentumEncoder",
    "NegativeQueue",
    "PseudoLabelBalancedSampler",
    "__version__",
    "attribute_loss",
    "attributes",
    "distributed",
]
