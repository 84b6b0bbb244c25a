"""The trajectory augmentations (paper §3.4.2) shift, random_mask and subset, and what all
four share: validity, shapes, seeding, gradients, bad input. Simplify: `test_simplify`."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch
from _augment_cases import AUGMENTATIONS, F64, cases, polylines
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast.augment import random_mask, shift, simplify, subset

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
