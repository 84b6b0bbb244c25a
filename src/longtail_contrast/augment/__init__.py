"""Attribute-guided trajectory augmentation (SAIL §3.4): four augmentations and their policy."""

from .functional import random_mask, shift, simplify, subset
from .guided import AttributeGuidedAugmenter, AugmentedView, Strategy

__all__ = [
    "AttributeGuidedAugmenter",
    "AugmentedView",
    "Strategy",
    "random_mask",
    "shift",
    "simplify",
    "subset",
]
