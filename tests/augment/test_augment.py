"""The four trajectory augmentations (paper §3.4.2): simplify (RDP), shift,
random_mask and subset. RDP is re-derived by the textbook recursion in pure Python floats."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import pytest
import torch
from hypothesis import assume, given
from hypothesis import strategies as st

from longtail_contrast.augment import random_mask, shift, simplify, subset

F64 = torch.float64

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


# ---------------------------------------------------------------------------- data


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


# ---------------------------------------------------------------------------- shift


@given(case=cases, magnitude=st.floats(0.0, 10.0), seed=st.integers(0, 2**31 - 1))
def test_shift_moves_each_trajectory_rigidly_by_at_most_the_magnitude(
    case: dict, magnitude: float, seed: int
) -> None:
    traj, valid = polylines(**case)
    out, out_valid = shift(traj, valid, magnitude, torch.Generator().manual_seed(seed))
    assert torch.equal(out_valid, valid)
    offset = out - traj
    assert (offset[valid].abs() <= magnitude * (1 + 1e-12) + 1e-12).all()
    for row in range(traj.shape[0]):
        moved = offset[row][valid[row]]
        if moved.shape[0]:
            torch.testing.assert_close(moved, moved[:1].expand_as(moved), rtol=0, atol=1e-12)
    assert (out[~valid] == 0).all()


def test_shift_offsets_are_uniform_in_the_box() -> None:
    traj = torch.zeros(20000, 1, 2)
    out, _ = shift(traj, None, 2.0, torch.Generator().manual_seed(0))
    offset = out[:, 0]
    assert offset.abs().max() <= 2.0
    # U(-2, 2): mean 0 (sd of the mean 0.008), variance 4/3
    assert offset.mean(dim=0).abs().max() < 0.05
    torch.testing.assert_close(offset.var(dim=0), torch.full((2,), 4 / 3), rtol=0.05, atol=0)


def test_shift_per_sample_magnitude_zero_is_the_identity() -> None:
    traj, valid = polylines(seed=1, n=4, steps=6)
    magnitude = torch.tensor([0.0, 1.0, 0.0, 1.0])
    out, _ = shift(traj, valid, magnitude, torch.Generator().manual_seed(0))
    assert torch.equal(out[[0, 2]], traj[[0, 2]])
    assert not torch.equal(out[[1, 3]], traj[[1, 3]])


# ---------------------------------------------------------------------------- random_mask


def test_mask_keeps_each_valid_point_with_probability_rho() -> None:
    traj, valid = polylines(seed=2, n=2000, steps=10, drop=0.2)
    rho = 0.3
    _, keep = random_mask(traj, valid, rho, torch.Generator().manual_seed(0), keep_last=False)
    trials = int(valid.sum())
    kept = int(keep.sum())
    sd = math.sqrt(trials * rho * (1 - rho))
    assert abs(kept - rho * trials) < 4 * sd  # binomial tolerance, fixed seed
    # and independently of the time step
    per_step = keep.sum(dim=0) / valid.sum(dim=0)
    assert (per_step - rho).abs().max() < 0.05


def test_mask_protects_the_last_valid_point_by_default() -> None:
    traj, valid = polylines(seed=4, n=500, steps=8, drop=0.3)
    _, keep = random_mask(traj, valid, 0.05, torch.Generator().manual_seed(0))
    time = torch.arange(8)
    last = torch.where(valid, time, -1).amax(dim=1)
    rows = (last >= 0).nonzero().squeeze(1)
    assert keep[rows, last[rows]].all()
    assert (keep.sum(dim=1) >= 1)[rows].all()


def test_mask_keep_prob_one_is_the_identity_and_kept_points_are_unchanged() -> None:
    traj, valid = polylines(seed=6, n=10, steps=9, drop=0.2)
    out, keep = random_mask(traj, valid, 1.0, torch.Generator().manual_seed(0), keep_last=False)
    assert torch.equal(keep, valid) and torch.equal(out, traj)
    out, keep = random_mask(traj, valid, 0.5, torch.Generator().manual_seed(0))
    assert torch.equal(out[keep], traj[keep]) and (out[~keep] == 0).all()


def test_mask_per_sample_keep_prob() -> None:
    traj, valid = polylines(seed=8, n=400, steps=10)
    rho = torch.tensor([1.0, 0.2]).repeat(200)
    _, keep = random_mask(traj, valid, rho, torch.Generator().manual_seed(0), keep_last=False)
    assert keep[0::2].all()
    assert abs(keep[1::2].float().mean().item() - 0.2) < 0.03


# ---------------------------------------------------------------------------- subset


@given(case=cases, ratio=st.floats(0.01, 1.0), seed=st.integers(0, 2**31 - 1))
def test_subset_keeps_one_contiguous_run_of_ceil_gamma_n_valid_points(
    case: dict, ratio: float, seed: int
) -> None:
    traj, valid = polylines(**case)
    out, keep = subset(traj, valid, ratio, torch.Generator().manual_seed(seed))
    assert not (keep & ~valid).any()
    for row in range(traj.shape[0]):
        ranks = keep[row][valid[row]].nonzero().squeeze(1).tolist()  # ranks among valid points
        count = int(valid[row].sum())
        assert len(ranks) == math.ceil(ratio * count)
        if ranks:
            assert ranks == list(range(ranks[0], ranks[0] + len(ranks)))
    assert torch.equal(out[keep], traj[keep]) and (out[~keep] == 0).all()


def test_subset_start_is_uniform_over_the_possible_starts() -> None:
    traj, valid = polylines(seed=9, n=4000, steps=5)
    _, keep = subset(traj, valid, 0.4, torch.Generator().manual_seed(0))  # 2 of 5 points
    starts = keep.float().argmax(dim=1)
    counts = torch.bincount(starts, minlength=5)
    assert counts[4] == 0  # a run of 2 cannot start at the last point
    assert ((counts[:4].float() / 4000 - 0.25).abs() < 0.03).all()


def test_subset_anchored_at_the_end_keeps_the_most_recent_points() -> None:
    traj, valid = polylines(seed=10, n=30, steps=10, drop=0.3)
    _, keep = subset(traj, valid, 0.5, anchor="end")
    for row in range(30):
        steps = valid[row].nonzero().squeeze(1)
        k = math.ceil(0.5 * steps.numel())
        expected = torch.zeros(10, dtype=torch.bool)
        expected[steps[steps.numel() - k :]] = True
        assert torch.equal(keep[row], expected)


def test_subset_ratio_one_is_the_identity() -> None:
    traj, valid = polylines(seed=11, n=10, steps=7, drop=0.2)
    out, keep = subset(traj, valid, 1.0, torch.Generator().manual_seed(0))
    assert torch.equal(keep, valid) and torch.equal(out, traj)


# ---------------------------------------------------------------------------- all four


@pytest.mark.parametrize("name", sorted(AUGMENTATIONS))
@given(case=cases, seed=st.integers(0, 2**31 - 1))
def test_no_augmentation_creates_a_valid_point_or_a_nan(name: str, case: dict, seed: int) -> None:
    traj, valid = polylines(**case)
    out, out_valid = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(seed))
    assert not (out_valid & ~valid).any()
    assert torch.isfinite(out).all()
    assert (out[~out_valid] == 0).all()


@pytest.mark.parametrize("name", sorted(AUGMENTATIONS))
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_shapes_and_dtypes_are_preserved_and_inputs_untouched(
    name: str, dtype: torch.dtype
) -> None:
    traj, valid = polylines(seed=12, n=7, steps=9, dtype=dtype, drop=0.2)
    traj_copy, valid_copy = traj.clone(), valid.clone()
    out, out_valid = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(0))
    assert out.shape == traj.shape and out.dtype == dtype
    assert out_valid.shape == valid.shape and out_valid.dtype == torch.bool
    assert torch.equal(traj, traj_copy) and torch.equal(valid, valid_copy)


@pytest.mark.parametrize("name", sorted(AUGMENTATIONS))
def test_a_fixed_generator_gives_bit_identical_results(name: str) -> None:
    traj, valid = polylines(seed=13, n=50, steps=12, dtype=torch.float32, drop=0.2)
    first = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(42))
    second = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(42))
    assert torch.equal(first[0], second[0]) and torch.equal(first[1], second[1])


@pytest.mark.parametrize("name", ["shift", "random_mask", "subset"])
def test_different_seeds_give_different_views(name: str) -> None:
    traj, valid = polylines(seed=14, n=50, steps=12)
    first = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(1))
    second = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(2))
    assert not torch.equal(first[0], second[0])


@pytest.mark.parametrize("name", sorted(AUGMENTATIONS))
@pytest.mark.parametrize("shape", [(0, 5), (3, 0), (3, 1)])
def test_empty_batches_and_trajectories(name: str, shape: tuple[int, int]) -> None:
    traj = torch.ones(*shape, 2)
    valid = torch.ones(shape, dtype=torch.bool)
    out, out_valid = AUGMENTATIONS[name](traj, valid, torch.Generator().manual_seed(0))
    assert out.shape == traj.shape and out_valid.shape == valid.shape


def test_outputs_are_differentiable_with_respect_to_the_positions() -> None:
    traj, valid = polylines(seed=15, n=4, steps=6)
    traj.requires_grad_()
    for name, fn in AUGMENTATIONS.items():
        out, _ = fn(traj, valid, torch.Generator().manual_seed(0))
        (grad,) = torch.autograd.grad(out.sum(), traj)
        assert torch.isfinite(grad).all(), name


# ---------------------------------------------------------------------------- bad input


def test_bad_positions_raise_naming_traj() -> None:
    valid = torch.ones(2, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="traj"):
        simplify(torch.zeros(2, 3), valid, 0.1)
    with pytest.raises(ValueError, match="traj"):
        shift(torch.zeros(2, 3, 3), valid, 0.1)
    with pytest.raises(TypeError, match="traj"):
        random_mask(torch.zeros(2, 3, 2, dtype=torch.long), valid, 0.5)
    nan = torch.zeros(2, 3, 2)
    nan[1, 2, 0] = float("nan")
    for fn in (
        lambda t: simplify(t, valid, 0.1),
        lambda t: shift(t, valid, 0.1),
        lambda t: random_mask(t, valid, 0.5),
        lambda t: subset(t, valid, 0.5),
    ):
        with pytest.raises(ValueError, match="traj contains NaN"):
            fn(nan)
    with pytest.raises(ValueError, match="traj contains NaN"):
        simplify(torch.full((2, 3, 2), float("inf")), valid, 0.1)


def test_bad_masks_raise_naming_valid() -> None:
    traj = torch.zeros(2, 3, 2)
    with pytest.raises(TypeError, match="valid"):
        simplify(traj, torch.ones(2, 3), 0.1)
    with pytest.raises(ValueError, match="valid"):
        subset(traj, torch.ones(2, 4, dtype=torch.bool), 0.5)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda t, v: simplify(t, v, -0.1), "epsilon"),
        (lambda t, v: simplify(t, v, float("nan")), "epsilon"),
        (lambda t, v: simplify(t, v, torch.tensor([0.1, -1.0])), "epsilon"),
        (lambda t, v: simplify(t, v, torch.tensor([0.1, 0.2, 0.3])), "epsilon"),
        (lambda t, v: shift(t, v, -1.0), "magnitude"),
        (lambda t, v: shift(t, v, float("inf")), "magnitude"),
        (lambda t, v: random_mask(t, v, 0.0), "keep_prob"),
        (lambda t, v: random_mask(t, v, 1.5), "keep_prob"),
        (lambda t, v: random_mask(t, v, torch.tensor([0.5, 0.0])), "keep_prob"),
        (lambda t, v: subset(t, v, 0.0), "ratio"),
        (lambda t, v: subset(t, v, 1.2), "ratio"),
        (lambda t, v: subset(t, v, -0.5), "ratio"),
        (lambda t, v: simplify(t, v, 0.1, fill="nearest"), "fill"),
        (lambda t, v: subset(t, v, 0.5, anchor="start"), "anchor"),
    ],
)
def test_bad_intensities_raise_value_error_naming_the_argument(call: Callable, name: str) -> None:
    traj, valid = torch.zeros(2, 3, 2), torch.ones(2, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match=name):
        call(traj, valid)


def test_non_numeric_intensity_raises_type_error() -> None:
    traj, valid = torch.zeros(2, 3, 2), torch.ones(2, 3, dtype=torch.bool)
    with pytest.raises(TypeError, match="epsilon"):
        simplify(traj, valid, "0.1")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="ratio"):
        subset(traj, valid, torch.tensor([True, False]))
