"""Long-tail evaluation subsets and the attribute normaliser (paper §"Long-tail Evaluation
Subsets"): Top p % masks by a stable descending sort of the valid samples, the
Top 1-5 % / Rest / All subsets, and ``AttributeNormalizer`` (log1p + standardisation, quantiles).
"""

from __future__ import annotations

import io
import math
from fractions import Fraction

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor, nn

from longtail_contrast.attributes import AttributeNormalizer, tail_mask, tail_subsets

F64 = torch.float64
PERCENTS = (1, 2, 3, 4, 5)
KEYS = {"Top 1%", "Top 2%", "Top 3%", "Top 4%", "Top 5%", "Rest", "All"}


def expected_size(percent: float, n_valid: int) -> int:
    """ceil(percent / 100 * n_valid) in exact arithmetic (no 0.07 * 100 = 7.000000000000001)."""
    return math.ceil(Fraction(percent) * n_valid / 100)


def reference_tail(values: Tensor, percent: float, valid: Tensor | None = None) -> list[bool]:
    """Stable descending order of the valid samples (lowest index first among equal values)."""
    n = values.shape[0]
    valid_list = [True] * n if valid is None else valid.tolist()
    order = sorted((i for i in range(n) if valid_list[i]), key=lambda i: (-float(values[i]), i))
    chosen = set(order[: expected_size(percent, len(order))])
    return [i in chosen for i in range(n)]


@st.composite
def tail_inputs(draw, max_n: int = 300) -> tuple[Tensor, Tensor | None]:
    n = draw(st.integers(0, max_n))
    seed = draw(st.integers(0, 2**31 - 1))
    g = torch.Generator().manual_seed(seed)
    kind = draw(st.sampled_from(["ties", "continuous", "constant"]))
    if kind == "ties":
        values = torch.randint(0, 4, (n,), generator=g).double()
    elif kind == "continuous":
        values = torch.randn(n, generator=g, dtype=F64)
    else:
        values = torch.full((n,), 2.5, dtype=F64)
    p_invalid = draw(st.sampled_from([None, 0.0, 0.3, 0.9]))
    valid = None if p_invalid is None else torch.rand(n, generator=g) >= p_invalid
    return values, valid


# ================================================================ tail_mask


@pytest.mark.parametrize("n", [1, 7, 20, 99, 100, 101, 250, 1000, 1234])
@pytest.mark.parametrize("percent", [1, 2, 3, 4, 5, 0.5, 2.5, 7, 37.5, 100])
def test_tail_size_is_ceil_of_percent_times_n(n: int, percent: float) -> None:
    values = torch.randn(n, generator=torch.Generator().manual_seed(n), dtype=F64)
    mask = tail_mask(values, percent)
    assert mask.dtype == torch.bool
    assert mask.shape == (n,)
    assert int(mask.sum()) == expected_size(percent, n)


def test_tail_sizes_hand_computed() -> None:
    values = torch.arange(100, dtype=F64)
    assert [int(tail_mask(values, p).sum()) for p in PERCENTS] == [1, 2, 3, 4, 5]
    values = torch.arange(250, dtype=F64)
    assert [int(tail_mask(values, p).sum()) for p in PERCENTS] == [3, 5, 8, 10, 13]
    assert int(tail_mask(torch.arange(10, dtype=F64), 1).sum()) == 1  # ceil(0.1)
    assert int(tail_mask(torch.arange(10, dtype=F64), 100).sum()) == 10
    assert int(tail_mask(torch.arange(700, dtype=F64), 7).sum()) == 49  # not 50


def test_tail_picks_the_largest_values() -> None:
    values = torch.tensor([0.3, 9.0, -1.0, 4.0, 8.5, 0.0, 7.0, 2.0, 1.0, 3.0])
    assert tail_mask(values, 20).tolist() == [
        False, True, False, False, True, False, False, False, False, False,
    ]  # fmt: skip
    assert tail_mask(values, 30).nonzero().flatten().tolist() == [1, 4, 6]
    assert tail_mask(values, 5).nonzero().flatten().tolist() == [1]


def test_tail_ties_are_broken_by_the_lowest_index() -> None:
    values = torch.tensor([1.0, 5.0, 5.0, 5.0, 3.0, 5.0])
    # 50 % of 6 -> 3 samples: the first three 5s
    assert tail_mask(values, 50).nonzero().flatten().tolist() == [1, 2, 3]
    values = torch.ones(8)
    assert tail_mask(values, 25).nonzero().flatten().tolist() == [0, 1]
    # among equal values the invalid ones are skipped, the next index takes the place
    valid = torch.tensor([True, False, True, True, True, True, True, True])
    assert tail_mask(values, 25, valid).nonzero().flatten().tolist() == [0, 2]


def test_invalid_samples_are_never_in_the_tail() -> None:
    values = torch.tensor([100.0, 1.0, 2.0, 50.0, 3.0, 4.0])
    valid = torch.tensor([False, True, True, False, True, True])
    mask = tail_mask(values, 50, valid)  # ceil(0.5 * 4) = 2 of the 4 valid samples
    assert mask.tolist() == [False, False, False, False, True, True]
    assert tail_mask(values, 100, valid).tolist() == valid.tolist()
    nothing = torch.zeros(6, dtype=torch.bool)
    assert tail_mask(values, 5, nothing).tolist() == [False] * 6
    assert tail_mask(torch.zeros(0, dtype=F64), 5).shape == (0,)


def test_tail_mask_float32_and_does_not_mutate() -> None:
    values = torch.tensor([3.0, 1.0, 2.0], dtype=torch.float32)
    copy = values.clone()
    assert tail_mask(values, 34).tolist() == [True, False, True]  # ceil(1.02) = 2
    assert torch.equal(values, copy)


@pytest.mark.parametrize("percent", [0, -1, 100.5, 1000, math.nan, math.inf])
def test_tail_percent_outside_0_100_raises(percent: float) -> None:
    with pytest.raises(ValueError, match="top_percent"):
        tail_mask(torch.arange(10, dtype=F64), percent)


def test_tail_mask_bad_input() -> None:
    with pytest.raises(ValueError, match="values"):
        tail_mask(torch.zeros(4, 2), 5)
    with pytest.raises(ValueError, match="valid"):
        tail_mask(torch.zeros(4), 5, torch.ones(5, dtype=torch.bool))
    with pytest.raises(TypeError):
        tail_mask(torch.zeros(4), 5, torch.ones(4))
    with pytest.raises(ValueError, match="values"):
        tail_mask(torch.tensor([1.0, math.nan, 2.0]), 50)


@given(tail_inputs(), st.sampled_from([1, 2, 3, 4, 5, 0.5, 12.5, 50, 100]))
def test_tail_mask_matches_a_stable_descending_sort(
    inputs: tuple[Tensor, Tensor | None], percent: float
) -> None:
    values, valid = inputs
    mask = tail_mask(values, percent, valid)
    assert mask.tolist() == reference_tail(values, percent, valid)


# ================================================================ tail_subsets


def test_subset_keys_and_definitions() -> None:
    g = torch.Generator().manual_seed(0)
    values = torch.randn(1000, generator=g, dtype=F64)
    valid = torch.rand(1000, generator=g) > 0.2
    subsets = tail_subsets(values, valid=valid)
    assert set(subsets) == KEYS
    for key, mask in subsets.items():
        assert mask.dtype == torch.bool and mask.shape == (1000,), key
    n_valid = int(valid.sum())
    for p in PERCENTS:
        assert torch.equal(subsets[f"Top {p}%"], tail_mask(values, p, valid))
        assert int(subsets[f"Top {p}%"].sum()) == expected_size(p, n_valid)
    assert torch.equal(subsets["All"], valid)
    assert torch.equal(subsets["Rest"], valid & ~subsets["Top 5%"])
    assert int(subsets["Rest"].sum()) == n_valid - expected_size(5, n_valid)


def test_subsets_all_valid_by_default() -> None:
    values = torch.arange(200, dtype=F64)
    subsets = tail_subsets(values)
    assert bool(subsets["All"].all())
    assert subsets["Top 1%"].nonzero().flatten().tolist() == [198, 199]
    assert subsets["Top 5%"].nonzero().flatten().tolist() == list(range(190, 200))
    assert subsets["Rest"].nonzero().flatten().tolist() == list(range(190))


def test_custom_percents() -> None:
    values = torch.arange(40, dtype=F64).flip(0)  # the largest value sits at index 0
    subsets = tail_subsets(values, percents=(10, 50, 25))
    assert set(subsets) == {"Top 10%", "Top 25%", "Top 50%", "Rest", "All"}
    assert subsets["Top 10%"].nonzero().flatten().tolist() == [0, 1, 2, 3]
    assert subsets["Top 25%"].nonzero().flatten().tolist() == list(range(10))
    # Rest: outside the LARGEST Top subset (50 %), whatever the order of ``percents``
    assert subsets["Rest"].nonzero().flatten().tolist() == list(range(20, 40))


def test_subsets_bad_percent_raises() -> None:
    with pytest.raises(ValueError):
        tail_subsets(torch.arange(10, dtype=F64), percents=(1, 0))
    with pytest.raises(ValueError):
        tail_subsets(torch.arange(10, dtype=F64), percents=(5, 101))


@given(tail_inputs())
def test_subsets_are_nested_and_partition_all(inputs: tuple[Tensor, Tensor | None]) -> None:
    values, valid = inputs
    subsets = tail_subsets(values, valid=valid)
    assert set(subsets) == KEYS
    every = torch.ones_like(values, dtype=torch.bool) if valid is None else valid
    assert torch.equal(subsets["All"], every)
    previous = torch.zeros_like(every)
    for p in PERCENTS:
        top = subsets[f"Top {p}%"]
        assert not bool((previous & ~top).any()), p  # Top (p-1) % is inside Top p %
        assert not bool((top & ~every).any()), p  # invalid samples never in a Top subset
        assert top.tolist() == reference_tail(values, p, valid)
        previous = top
    assert not bool((subsets["Rest"] & subsets["Top 5%"]).any())
    assert torch.equal(subsets["Rest"] | subsets["Top 5%"], every)


# ================================================================ AttributeNormalizer


def lognormal(n: int, a: int = 3, seed: int = 0) -> Tensor:
    g = torch.Generator().manual_seed(seed)
    scales = torch.tensor([1.0, 0.3, 5.0, 2.0, 0.1][:a], dtype=F64)
    return scales * torch.exp(torch.randn(n, a, generator=g, dtype=F64))


def test_is_a_module_and_fit_returns_self() -> None:
    norm = AttributeNormalizer()
    assert isinstance(norm, nn.Module)
    assert norm.fit(lognormal(50)) is norm


@pytest.mark.parametrize("method", ["log1p_standard", "quantile"])
def test_transform_before_fit_raises(method: str) -> None:
    norm = AttributeNormalizer(3, method=method)
    with pytest.raises(RuntimeError):
        norm.transform(lognormal(5))
    with pytest.raises(RuntimeError):
        norm.inverse_transform(torch.zeros(5, 3, dtype=F64))


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="method"):
        AttributeNormalizer(3, method="minmax")
    norm = AttributeNormalizer(3)
    with pytest.raises(ValueError):
        norm.fit(lognormal(20, a=2))  # wrong number of attributes
    bad = lognormal(20)
    bad[3, 1] = math.nan
    with pytest.raises(ValueError):
        norm.fit(bad)
    norm.fit(lognormal(20))
    with pytest.raises(ValueError):
        norm.transform(bad)
    with pytest.raises(ValueError):
        norm.transform(lognormal(20, a=4))
    with pytest.raises(ValueError):
        norm.transform(torch.zeros(3, dtype=F64))  # not (N, A)
    quantile = AttributeNormalizer(3, method="quantile")
    with pytest.raises(ValueError):
        quantile.fit(bad)


def test_log1p_standard_is_a_standardisation_of_log1p() -> None:
    x = lognormal(500)
    z = AttributeNormalizer(3, method="log1p_standard").fit(x).transform(x)
    assert z.shape == (500, 3)
    logs = torch.log1p(x)
    mu = logs.mean(dim=0)
    torch.testing.assert_close(z.double().mean(dim=0), torch.zeros(3, dtype=F64), atol=1e-5, rtol=0)
    # either standard-deviation convention is fine, as long as one is used throughout
    matches = []
    for correction in (0, 1):
        sigma = logs.std(dim=0, correction=correction)
        matches.append(torch.allclose(z.double(), (logs - mu) / sigma, rtol=1e-5, atol=1e-5))
    assert any(matches)


def test_log1p_standard_hand_computed() -> None:
    # log1p of e-1, e^3-1 -> 1 and 3: mean 2, deviations -1, +1 -> z = -+1 (population sigma 1)
    # or -+1/sqrt(2) (sample sigma sqrt(2))
    x = torch.tensor([[math.e - 1, 0.0], [math.e**3 - 1, 0.0]], dtype=F64)
    norm = AttributeNormalizer(2).fit(x)
    z = norm.transform(x).double()
    assert z[0, 0] < 0 < z[1, 0]
    torch.testing.assert_close(z[0, 0], -z[1, 0])
    assert abs(float(z[0, 0])) in (pytest.approx(1.0), pytest.approx(1 / math.sqrt(2)))
    # a constant attribute has sigma floored at 1e-6: zero on the training value, finite off it
    assert z[:, 1].tolist() == [0.0, 0.0]
    off = norm.transform(torch.tensor([[1.0, 1e-7]], dtype=F64))
    assert bool(torch.isfinite(off).all())


def test_log1p_standard_clips_negative_values_to_zero() -> None:
    norm = AttributeNormalizer(3).fit(lognormal(100))
    negative = torch.tensor([[-3.0, -1.0, -0.5]], dtype=F64)
    torch.testing.assert_close(
        norm.transform(negative), norm.transform(torch.zeros(1, 3, dtype=F64))
    )


def test_single_training_row_gives_no_nan() -> None:
    for method in ("log1p_standard", "quantile"):
        norm = AttributeNormalizer(3, method=method).fit(torch.tensor([[1.0, 2.0, 3.0]]))
        z = norm.transform(torch.tensor([[1.0, 2.0, 3.0], [0.5, 5.0, 30.0]]))
        assert bool(torch.isfinite(z).all()), (method, z)
        if method == "log1p_standard":
            assert z[0].tolist() == [0.0, 0.0, 0.0]
        else:
            assert bool(((z >= 0) & (z <= 1)).all())


@pytest.mark.parametrize("method", ["log1p_standard", "quantile"])
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_inverse_transform_round_trip(method: str, dtype: torch.dtype) -> None:
    train = lognormal(400, seed=1)
    norm = AttributeNormalizer(3, method=method).fit(train.to(dtype))
    if method == "quantile":
        # inside the training range the piecewise-linear CDF is invertible
        g = torch.Generator().manual_seed(2)
        low, high = train.min(dim=0).values, train.max(dim=0).values
        x = low + (high - low) * torch.rand(200, 3, generator=g, dtype=F64)
    else:
        x = lognormal(200, seed=3)
    x = x.to(dtype)
    back = norm.inverse_transform(norm.transform(x))
    assert back.shape == x.shape
    tol = 1e-4 if dtype == torch.float32 else 1e-5
    torch.testing.assert_close(back.double(), x.double(), rtol=tol, atol=tol)


def test_quantile_hand_computed() -> None:
    k = torch.arange(101, dtype=F64)
    # 101 training values 0..100 -> the stored quantiles are exactly k (any interpolation)
    train = torch.stack([k, 2 * k, k**2], dim=1)
    norm = AttributeNormalizer(3, method="quantile").fit(train)
    x = torch.tensor([[37.5, 75.0, 30.0], [0.0, 0.0, 0.0], [100.0, 200.0, 10000.0]], dtype=F64)
    u = norm.transform(x).double()
    # column 3: 30 lies between 5^2 = 25 and 6^2 = 36 -> 0.05 + 0.01 * 5/11
    expected = torch.tensor(
        [[0.375, 0.375, 0.05 + 0.01 * 5 / 11], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], dtype=F64
    )
    torch.testing.assert_close(u, expected, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(norm.inverse_transform(expected).double(), x, rtol=1e-6, atol=1e-5)
    # outside the training range: clamped to [0, 1]
    outside = norm.transform(torch.tensor([[-5.0, -1.0, -3.0], [1e3, 1e4, 1e6]], dtype=F64))
    assert outside.tolist() == [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]


def test_quantile_outputs_in_unit_interval_and_monotone() -> None:
    train = lognormal(1000, seed=4)
    norm = AttributeNormalizer(3, method="quantile").fit(train)
    grid = torch.linspace(-1.0, 1.5 * float(train.max()), 5000, dtype=F64)
    u = norm.transform(grid[:, None].expand(-1, 3).contiguous()).double()
    assert bool(((u >= 0) & (u <= 1)).all())
    assert bool((u.diff(dim=0) >= 0).all())
    assert u[0].tolist() == [0.0, 0.0, 0.0] and u[-1].tolist() == [1.0, 1.0, 1.0]
    # it is an empirical CDF: the training medians map to 1/2, uniform data to itself
    median = train.median(dim=0).values
    torch.testing.assert_close(
        norm.transform(median[None]).double()[0], torch.full((3,), 0.5, dtype=F64), atol=0.01,
        rtol=0,
    )  # fmt: skip
    uniform = torch.rand(20000, 3, generator=torch.Generator().manual_seed(5), dtype=F64)
    unorm = AttributeNormalizer(3, method="quantile").fit(uniform)
    probe = torch.linspace(0, 1, 101, dtype=F64)[:, None].expand(-1, 3)
    torch.testing.assert_close(unorm.transform(probe).double(), probe, atol=0.02, rtol=0)


def test_quantile_with_ties_is_finite_and_monotone() -> None:
    g = torch.Generator().manual_seed(6)
    train = torch.randint(0, 3, (300, 3), generator=g).double()  # mostly repeated quantiles
    train[:, 2] = 0.0  # a constant attribute
    norm = AttributeNormalizer(3, method="quantile").fit(train)
    grid = torch.linspace(-1, 4, 501, dtype=F64)[:, None].expand(-1, 3).contiguous()
    u = norm.transform(grid).double()
    assert bool(torch.isfinite(u).all())
    assert bool(((u >= 0) & (u <= 1)).all())
    assert bool((u.diff(dim=0) >= 0).all())
    back = norm.inverse_transform(u)
    assert bool(torch.isfinite(back).all())


@pytest.mark.parametrize("method", ["log1p_standard", "quantile"])
def test_state_dict_round_trip_gives_identical_transforms(method: str) -> None:
    train = lognormal(300, seed=7)
    norm = AttributeNormalizer(3, method=method).fit(train)
    state = norm.state_dict()
    assert state, "the fitted state must live in persistent buffers"
    assert all(isinstance(v, Tensor) for v in state.values())
    assert set(dict(norm.named_buffers())) <= set(state)  # every buffer is persistent
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    fresh = AttributeNormalizer(3, method=method)
    fresh.load_state_dict(torch.load(buffer))
    x = lognormal(50, seed=8)
    assert torch.equal(fresh.transform(x), norm.transform(x))
    z = norm.transform(x)
    assert torch.equal(fresh.inverse_transform(z), norm.inverse_transform(z))


def test_refit_replaces_the_state() -> None:
    for method in ("log1p_standard", "quantile"):
        a, b = lognormal(200, seed=9), 3 * lognormal(150, seed=10)
        refit = AttributeNormalizer(3, method=method).fit(a).fit(b)
        fresh = AttributeNormalizer(3, method=method).fit(b)
        x = lognormal(20, seed=11)
        torch.testing.assert_close(refit.transform(x), fresh.transform(x), rtol=0, atol=0)


def test_one_attribute() -> None:
    x = lognormal(100, a=1)
    norm = AttributeNormalizer(1).fit(x)
    assert norm.transform(x).shape == (100, 1)
