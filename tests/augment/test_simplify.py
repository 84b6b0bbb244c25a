"""Simplify (RDP, paper §3.4.2), re-derived by the textbook recursion in pure Python floats."""

from __future__ import annotations

import itertools
import math

import torch
from _augment_cases import F64, cases, polylines
from hypothesis import assume, given
from hypothesis import strategies as st

from longtail_contrast.augment import simplify

# ---------------------------------------------------------------------------- the textbook RDP


def segment_distance(
    p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]
) -> float:
    """Euclidean distance from p to the segment [a, b] (to a itself when a == b)."""
    abx, aby = b[0] - a[0], b[1] - a[1]
    length2 = abx * abx + aby * aby
    if length2 == 0.0:
        return math.hypot(p[0] - a[0], p[1] - a[1])
    t = ((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / length2
    t = min(1.0, max(0.0, t))
    return math.hypot(p[0] - (a[0] + t * abx), p[1] - (a[1] + t * aby))


def textbook_rdp(points: list[tuple[float, float]], epsilon: float) -> tuple[list[int], float]:
    """Indices RDP keeps, and the smallest relative margin of any of its decisions.

    The margin is how close a decision came to going the other way: the farthest distance
    against epsilon, and the farthest against the runner-up (a near tie could pick another
    point). Tests of float32 inputs skip cases decided by less than float32 rounding.
    """
    if len(points) <= 2:
        return list(range(len(points))), math.inf
    kept = {0, len(points) - 1}
    margin = math.inf

    def recurse(start: int, end: int) -> None:
        nonlocal margin
        if end - start < 2:
            return
        distances = [
            segment_distance(points[i], points[start], points[end]) for i in range(start + 1, end)
        ]
        farthest, index = -1.0, -1
        for offset, distance in enumerate(distances):
            if distance > farthest:  # strict: the first of equal distances wins
                farthest, index = distance, start + 1 + offset
        scale = max(farthest, epsilon, 1e-30)
        margin = min(margin, abs(farthest - epsilon) / scale)
        others = sorted(distances)[:-1]
        if others:
            margin = min(margin, (farthest - others[-1]) / scale)
        if farthest > epsilon:
            kept.add(index)
            recurse(start, index)
            recurse(index, end)

    recurse(0, len(points) - 1)
    return sorted(kept), margin


def expected_keep(
    traj: torch.Tensor, valid: torch.Tensor, epsilon: list[float]
) -> tuple[torch.Tensor, float]:
    """The textbook's keep mask over the valid points of each row, and its smallest margin."""
    keep = torch.zeros_like(valid)
    margin = math.inf
    for row in range(traj.shape[0]):
        steps = valid[row].nonzero().squeeze(1).tolist()
        points = [(float(traj[row, t, 0]), float(traj[row, t, 1])) for t in steps]
        kept, row_margin = textbook_rdp(points, epsilon[row])
        margin = min(margin, row_margin)
        for index in kept:
            keep[row, steps[index]] = True
    return keep, margin


# ---------------------------------------------------------------------------- simplify (RDP)


@given(case=cases, epsilon=st.floats(0.0, 3.0), per_sample=st.booleans())
def test_simplify_keeps_what_the_textbook_recursion_keeps(
    case: dict, epsilon: float, per_sample: bool
) -> None:
    traj, valid = polylines(**case)
    n = case["n"]
    tolerance = torch.linspace(0.0, epsilon, n, dtype=F64) if per_sample else epsilon
    out, keep = simplify(traj, valid, tolerance)
    epsilons = tolerance.tolist() if per_sample else [epsilon] * n
    expected, _ = expected_keep(traj, valid, epsilons)
    assert torch.equal(keep, expected)
    assert torch.equal(out, traj * expected.unsqueeze(2))


@given(case=cases, epsilon=st.floats(0.05, 3.0))
def test_simplify_float32_keeps_what_the_textbook_keeps(case: dict, epsilon: float) -> None:
    traj, valid = polylines(**case, dtype=torch.float32)
    expected, margin = expected_keep(traj, valid, [epsilon] * case["n"])
    assume(margin > 1e-4)  # decisions closer than float32 rounding may legitimately differ
    out, keep = simplify(traj, valid, epsilon)
    assert out.dtype == torch.float32
    assert torch.equal(keep, expected)


@given(case=cases, epsilon=st.floats(0.0, 5.0))
def test_simplify_always_keeps_the_first_and_last_valid_points(case: dict, epsilon: float) -> None:
    traj, valid = polylines(**case)
    _, keep = simplify(traj, valid, epsilon)
    time = torch.arange(valid.shape[1])
    for row in range(valid.shape[0]):
        steps = time[valid[row]]
        if steps.numel():
            assert keep[row, steps[0]] and keep[row, steps[-1]]


@given(case=cases, epsilon=st.floats(0.05, 3.0), offset=st.sampled_from([1e3, -2e4, 3e5]))
def test_simplify_float32_far_from_the_origin_keeps_what_the_textbook_keeps(
    case: dict, epsilon: float, offset: float
) -> None:
    # global map coordinates: float32 positions of 1e5 m are exact to 1/64 m, and the
    # distances must not lose more than that
    traj, valid = polylines(**case)
    far = ((traj + offset) * valid.unsqueeze(2)).to(torch.float32)
    expected, margin = expected_keep(far, valid, [epsilon] * case["n"])
    assume(margin > 1e-4)
    assert torch.equal(simplify(far, valid, epsilon)[1], expected)


def test_simplify_with_zero_tolerance_keeps_every_non_collinear_point() -> None:
    traj, valid = polylines(seed=3, n=50, steps=12)
    _, keep = simplify(traj, valid, 0.0)
    assert torch.equal(keep, valid)


def test_simplify_with_zero_tolerance_drops_exactly_collinear_points() -> None:
    # strict "> epsilon": a point at distance exactly 0 from its segment is dropped at epsilon = 0
    traj = torch.tensor(
        [
            [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [7.0, 7.0]],  # straight, uneven steps
            [[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [3.0, 0.0], [4.0, 0.0]],  # backtracking on a line
            [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0]],  # a corner
        ]
    )
    _, keep = simplify(traj, None, 0.0)
    expected = torch.tensor(
        [
            [True, False, False, False, True],
            [True, False, False, False, True],
            [True, False, True, False, True],
        ]
    )
    assert torch.equal(keep, expected)


def test_simplify_measures_the_distance_to_the_segment_not_the_line() -> None:
    # the middle point lies on the line through the end points but 3 m beyond the segment
    traj = torch.tensor([[[0.0, 0.0], [4.0, 0.0], [1.0, 0.0]]])
    _, keep = simplify(traj, None, 2.0)
    assert keep.tolist() == [[True, True, True]]
    _, keep = simplify(traj, None, 3.5)
    assert keep.tolist() == [[True, False, True]]


def test_simplify_closed_loop_uses_the_distance_to_the_end_point() -> None:
    # first == last: the "segment" is a point and the distance is the distance to it
    traj = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]]])
    _, keep = simplify(traj, None, 1.2)  # (1, 1) is sqrt(2) away, the rest 1 away
    assert keep.tolist() == [[True, False, True, False, True]]


@given(case=cases, epsilon=st.floats(0.0, 3.0))
def test_simplify_never_makes_an_invalid_point_valid_or_nonzero(case: dict, epsilon: float) -> None:
    traj, valid = polylines(**case)
    for fill in ("drop", "interpolate"):
        out, keep = simplify(traj, valid, epsilon, fill=fill)
        assert not (keep & ~valid).any()
        assert (out[~keep] == 0).all()


def test_simplify_ignores_what_is_stored_at_invalid_steps() -> None:
    traj, valid = polylines(seed=5, n=20, steps=10, drop=0.3)
    garbage = traj + 100 * (~valid).unsqueeze(2)  # the convention says zeros; be robust anyway
    assert torch.equal(simplify(garbage, valid, 0.5)[1], simplify(traj, valid, 0.5)[1])
    assert (simplify(garbage, valid, 0.5)[0][~valid] == 0).all()


@given(case=cases, epsilon=st.floats(0.0, 3.0))
def test_interpolate_puts_dropped_points_on_the_segment_between_kept_neighbours(
    case: dict, epsilon: float
) -> None:
    traj, valid = polylines(**case)
    out, out_valid = simplify(traj, valid, epsilon, fill="interpolate")
    _, keep = simplify(traj, valid, epsilon)
    assert torch.equal(out_valid, valid)
    assert torch.equal(out[keep], traj[keep])
    for row in range(traj.shape[0]):
        kept_steps = keep[row].nonzero().squeeze(1).tolist()
        for before, after in itertools.pairwise(kept_steps):
            for step in range(before + 1, after):
                if not valid[row, step]:
                    continue
                weight = (step - before) / (after - before)
                expected = traj[row, before] + weight * (traj[row, after] - traj[row, before])
                torch.testing.assert_close(out[row, step], expected, rtol=1e-12, atol=1e-12)


def test_per_sample_epsilon_equals_one_call_per_trajectory() -> None:
    traj, valid = polylines(seed=7, n=8, steps=15, drop=0.2)
    epsilon = torch.linspace(0.0, 2.0, 8)
    _, keep = simplify(traj, valid, epsilon)
    for row in range(8):
        _, alone = simplify(traj[row : row + 1], valid[row : row + 1], float(epsilon[row]))
        assert torch.equal(keep[row], alone[0])


def test_short_trajectories_are_unchanged() -> None:
    traj = torch.tensor(
        [[[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]], [[1.0, 2.0], [3.0, 4.0], [0.0, 0.0]]]
    )
    valid = torch.tensor([[True, False, False], [True, True, False]])
    out, keep = simplify(traj, valid, 0.1)
    assert torch.equal(keep, valid) and torch.equal(out, traj)


def test_simplify_the_docstring_example() -> None:
    traj = torch.tensor([[[0.0, 0.0], [1.0, 0.1], [2.0, -0.1], [3.0, 5.0], [4.0, 0.0]]])
    assert simplify(traj, None, 0.5)[1].tolist() == [[True, False, True, True, True]]
