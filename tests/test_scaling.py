"""The power-of-two rescaling that k-means and the losses' unit vectors share, against a
literal reading of its rule (math.frexp, one value at a time)."""

from __future__ import annotations

import math

import torch
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast._scaling import power_of_two_scale


def literal_scale(peak: float) -> float:
    if peak == 0 or not math.isfinite(peak):
        return 1.0
    mantissa, exponent = math.frexp(peak)
    assert 0.5 <= mantissa < 1
    return 1.0 if abs(exponent - 1) <= 32 else 2.0**-exponent


EDGES = [0.0, 2.0**-33, 2.0**-32 * 0.99, 2.0**-32, 1.0, 2.0**32, 2.0**33 * 0.99, 2.0**33,
         1e30, 1e-30, 3.0e38, float("inf"), float("nan")]  # fmt: skip


def test_the_edges_of_the_safe_range() -> None:
    got = power_of_two_scale(torch.tensor(EDGES, dtype=torch.float64)).tolist()
    assert got == [literal_scale(peak) for peak in EDGES]


@given(st.floats(min_value=0, max_value=3e38, allow_nan=False, allow_subnormal=False))
def test_a_scaled_peak_lands_in_half_to_one_exactly(peak: float) -> None:
    peak = float(torch.tensor(peak, dtype=torch.float32))  # a float32 peak, as read
    scale = float(power_of_two_scale(torch.tensor([peak]))[0])
    assert scale == literal_scale(peak)
    if scale != 1.0:
        scaled = torch.tensor([peak]) * scale  # in float32, exact: a power of two
        assert 0.5 <= float(scaled[0]) < 1 and float(scaled[0]) / scale == peak
