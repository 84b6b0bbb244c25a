"""longtail_contrast: long-tail trajectory prediction components from the SAIL paper."""

from . import attributes, augment, distributed, metrics
from .augment import AttributeGuidedAugmenter, AugmentedView, Strategy
from .capture import OutputCapture
from .clustering import EvolvingFeatureClustering
from .heads import AttributeHeads, AttributeOutput, attribute_loss
from .losses import AMCLLoss, FDCLLoss, NegativeQueue
from .momentum import CosineMomentumSchedule, MomentumEncoder
from .objective import LongTailObjective, agent_indices
from .samplers import PseudoLabelBalancedSampler

__version__ = "0.1.0"

__all__ = [
    "AMCLLoss",
    "AttributeGuidedAugmenter",
    "AttributeHeads",
    "AttributeOutput",
    "AugmentedView",
    "CosineMomentumSchedule",
    "EvolvingFeatureClustering",
    "FDCLLoss",
    "LongTailObjective",
    "MomentumEncoder",
    "NegativeQueue",
    "OutputCapture",
    "PseudoLabelBalancedSampler",
    "Strategy",
    "__version__",
    "agent_indices",
    "attribute_loss",
    "attributes",
    "augment",
    "distributed",
    "metrics",
]
