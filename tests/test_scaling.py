"""The power-of-two rescaling that k-means and the losses' unit vectors share, against a
literal reading of its rule (math.frexp, one value at a time)."""

from __future__ import annotations

import math

import torch
from hypothesis import example, given
from hypothesis import strategies as st

from longtail_contrast._scaling import all_safe, power_of_two_scale


def literal_scale(peak: float, largest: int = 1023) -> float:
    """The rule for a peak held in a dtype whose largest power of two is ``2^largest``."""
    if peak == 0 or not math.isfinite(peak):
        return 1.0
    mantissa, exponent = math.frexp(peak)
    assert 0.5 <= mantissa < 1
    return 1.0 if abs(exponent - 1) <= 32 else 2.0 ** min(-exponent, largest)


EDGES = [0.0, 2.0**-33, 2.0**-32 * 0.99, 2.0**-32, 1.0, 2.0**32, 2.0**33 * 0.99, 2.0**33,
         1e30, 1e-30, 3.0e38, float("inf"), float("nan")]  # fmt: skip


def test_the_edges_of_the_safe_range() -> None:
    got = power_of_two_scale(torch.tensor(EDGES, dtype=torch.float64)).tolist()
    assert got == [literal_scale(peak) for peak in EDGES]


@given(st.floats(min_value=0, max_value=3e38, allow_nan=False, allow_subnormal=False))
@example(1.401298464324817e-45)  # the smallest float32 subnormal: 2^149 overflowed float32
def test_a_scaled_float32_peak_lands_in_the_safe_range_exactly(peak: float) -> None:
    peak = float(torch.tensor(peak, dtype=torch.float32))  # a float32 peak, as read
    scale = power_of_two_scale(torch.tensor([peak]))
    assert scale.dtype == torch.float32 and float(scale[0]) == literal_scale(peak, largest=127)
    if float(scale[0]) != 1.0:
        scaled = float((torch.tensor([peak]) * scale)[0])  # in float32, exact: a power of two
        normal = peak >= torch.finfo(torch.float32).tiny
        assert 0.5 <= scaled < 1 if normal else 2.0**-22 <= scaled < 1
        assert scaled / float(scale[0]) == peak


def test_a_row_of_subnormal_float32_entries_has_a_finite_direction() -> None:
    """Its scale was 2^149, which overflows float32: the row became inf and NaN."""
    from longtail_contrast.losses._unit import unit_vectors

    rows = torch.tensor([[1.4e-45, 0.0], [3.0, 4.0]])
    torch.testing.assert_close(unit_vectors(rows, dim=1), torch.tensor([[1.0, 0.0], [0.6, 0.8]]))


@given(st.lists(st.sampled_from(EDGES) | st.floats(min_value=0, allow_nan=False), max_size=6))
def test_all_safe_is_true_exactly_where_no_peak_needs_a_scale(peaks: list[float]) -> None:
    """The cheap check says "nothing to scale" only where every literal scale is 1 and no
    peak is 0 or non-finite (those take the full rule, whose scale is 1 as well)."""
    tensor = torch.tensor(peaks, dtype=torch.float64)
    plain = all(literal_scale(p) == 1.0 and p != 0 and math.isfinite(p) for p in peaks)
    assert all_safe(tensor) is plain
    if all_safe(tensor):
        assert bool((power_of_two_scale(tensor) == 1).all())
