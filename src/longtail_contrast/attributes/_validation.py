"""Shape and value checks shared by the attribute functions."""

from __future__ import annotations

import math

from .._checks import check_positions, check_valid

__all__ = ["check_dt", "check_positions", "check_valid"]


def check_dt(dt: float) -> float:
    """The time step in seconds, a finite number > 0."""
    dt = float(dt)
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number of seconds > 0, got {dt}")
    return dt
