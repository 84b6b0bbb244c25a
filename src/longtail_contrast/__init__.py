"""longtail_contrast: long-tail trajectory prediction components from the SAIL paper."""

from importlib import metadata

from . import attributes, augment, distributed, metrics
from .augment import AttributeGuidedAugmenter, AugmentedView, Strategy
from .capture import OutputCapture
from .clustering import EvolvingFeatureClustering
from .heads import AttributeHeads, AttributeOutput, attribute_loss
from .indexing import AgentIndexMap, agent_indices
from .losses import AMCLLoss, FDCLLoss, NegativeQueue
from .momentum import CosineMomentumSchedule, MomentumEncoder
from .objective import LongTailObjective
from .samplers import PseudoLabelBalancedSampler

try:  # one place for the version: pyproject.toml
    __version__ = metadata.version("longtail-contrast")
except metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "AMCLLoss",
    "AgentIndexMap",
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
