"""Power-of-two rescaling: what keeps float32 squared norms and distances finite and normal for
features of any finite magnitude."""

from __future__ import annotations

import math

import torch
from torch import Tensor

# Peaks |x| within [2^-32, 2^33) are used as they are: a float32 squared norm or distance of
# up to 2^60 such entries neither overflows (2^128) nor falls below the normal range (2^-126),
# and stays above F.normalize's eps of 1e-12 at the low end.
SAFE_EXPONENT = 32
SAFE_LOW, SAFE_HIGH = 2.0**-SAFE_EXPONENT, 2.0 ** (SAFE_EXPONENT + 1)


def all_safe(peak: Tensor) -> bool:
    """Whether every element of ``peak`` (``|x|`` maxima) lies in ``[2^-32, 2^33)``, where
    `power_of_two_scale` is 1: one reduction and one sync, cheaper than the scales when, as
    almost always, nothing needs scaling. ``True`` for an empty ``peak``; ``False`` as soon
    as one element is 0 or not finite (whose scale is 1 too: the caller then computes the
    scales)."""
    if peak.numel() == 0:
        return True
    low, high = torch.aminmax(peak)
    return bool((low >= SAFE_LOW) & (high < SAFE_HIGH))


def power_of_two_scale(peak: Tensor) -> Tensor:
    """Per element of ``peak`` (``|x|`` maxima, any shape, in the dtype the values are scaled
    in): 1 where it is 0, non-finite or ``2^-32 <= peak < 2^33`` (``floor(log2 peak)`` within
    ``±32``); else the power of two that brings it into ``[0.5, 1)``, or, for a subnormal
    peak, the largest power of two of the dtype (which brings any subnormal float32 peak to at
    least ``2^-22``, inside the safe range).

    A power of two scales exactly, and what is computed from the scaled values (a direction, a
    clustering) does not depend on the scale.
    """
    _, exponent = torch.frexp(peak)  # peak = m 2^exponent, m in [0.5, 1)
    safe = (peak == 0) | ~torch.isfinite(peak) | ((exponent - 1).abs() <= SAFE_EXPONENT)
    # 2^-exponent overflows the dtype for a subnormal peak: the largest power of two instead
    largest = math.floor(math.log2(torch.finfo(peak.dtype).max))  # 127 in float32
    return torch.where(
        safe, 1.0, torch.ldexp(torch.ones_like(peak), (-exponent).clamp(max=largest))
    )
