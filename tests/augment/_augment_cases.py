"""The augmentation tests' random polylines, their hypothesis cases and the four
augmentations at fixed intensities."""

from __future__ import annotations

from collections.abc import Callable

import torch
from hypothesis import strategies as st

from longtail_contrast.augment import random_mask, shift, simplify, subset

F64 = torch.float64


def polylines(seed: int, n: int, steps: int, dtype: torch.dtype = F64, drop: float = 0.0):
    """Random-walk polylines (N, T, 2) with zeros at the invalid steps, and their mask."""
    generator = torch.Generator().manual_seed(seed)
    traj = torch.randn(n, steps, 2, generator=generator, dtype=F64).cumsum(dim=1).to(dtype)
    valid = torch.rand(n, steps, generator=generator) >= drop
    return traj * valid.unsqueeze(2), valid


cases = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**31 - 1),
        "n": st.integers(1, 6),
        "steps": st.integers(1, 14),
        "drop": st.sampled_from([0.0, 0.0, 0.2, 0.5]),
    }
)

AUGMENTATIONS: dict[str, Callable] = {
    "simplify": lambda t, v, g: simplify(t, v, 0.7),
    "simplify_interpolate": lambda t, v, g: simplify(t, v, 0.7, fill="interpolate"),
    "shift": lambda t, v, g: shift(t, v, 1.5, g),
    "random_mask": lambda t, v, g: random_mask(t, v, 0.6, g),
    "random_mask_all": lambda t, v, g: random_mask(t, v, 0.6, g, keep_last=False),
    "subset": lambda t, v, g: subset(t, v, 0.6, g),
    "subset_end": lambda t, v, g: subset(t, v, 0.6, g, anchor="end"),
}
