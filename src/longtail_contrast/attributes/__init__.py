"""Long-tail attributes (SAIL §3.3), state categories, tail subsets and their normaliser;
`flat_attributes` computes them for flat, PyG-style agents."""

from ._kinematics import last_valid_step
from .categories import CategoryThresholds, StateCategory, state_category
from .flat import constant_velocity, flat_attributes
from .measures import (
    StateComponents,
    collision_risk,
    finite_difference_velocity,
    prediction_error,
    state_complexity,
    state_components,
)
from .normalize import AttributeNormalizer
from .tails import tail_mask, tail_subsets

__all__ = [
    "AttributeNormalizer",
    "CategoryThresholds",
    "StateCategory",
    "StateComponents",
    "collision_risk",
    "constant_velocity",
    "finite_difference_velocity",
    "flat_attributes",
    "last_valid_step",
    "prediction_error",
    "state_category",
    "state_complexity",
    "state_components",
    "tail_mask",
    "tail_subsets",
]
