"""CosineMomentumSchedule and MomentumEncoder (paper §"Adaptive Contrastive Representation
Learning", eq. for m(e) and the θ_k update)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch import nn

from longtail_contrast import CosineMomentumSchedule, MomentumEncoder


def cosine_momentum(progress: float, base: float, final: float, total: float) -> float:
    """m(e) = m_f - (m_f - m_b) (1 + cos(pi e / E)) / 2 with e clamped to [0, E]."""
    e = min(max(progress, 0.0), total)
    return final - (final - base) * (1.0 + math.cos(math.pi * e / total)) / 2.0


momenta = st.floats(0.0, 1.0)
totals = st.floats(0.5, 500.0)


# ---------------------------------------------------------------------------- schedule


def test_defaults_are_the_papers_values() -> None:
    schedule = CosineMomentumSchedule()
    assert schedule(0) == pytest.approx(0.95, abs=1e-12)
    assert schedule(120) == pytest.approx(0.999, abs=1e-12)


@given(base=momenta, final=momenta, total=totals)
def test_starts_at_base_and_ends_at_final(base: float, final: float, total: float) -> None:
    schedule = CosineMomentumSchedule(base=base, final=final, total=total)
    assert schedule(0.0) == pytest.approx(base, abs=1e-12)
    assert schedule(total) == pytest.approx(final, abs=1e-12)


@given(base=momenta, final=momenta, total=totals, fraction=st.floats(0.0, 1.0))
def test_fractional_progress_follows_the_formula(
    base: float, final: float, total: float, fraction: float
) -> None:
    schedule = CosineMomentumSchedule(base=base, final=final, total=total)
    progress = fraction * total
    expected = cosine_momentum(progress, base, final, total)
    assert schedule(progress) == pytest.approx(expected, abs=1e-12)


def test_midpoint_is_the_average_of_base_and_final() -> None:
    schedule = CosineMomentumSchedule(base=0.9, final=0.99, total=10)
    assert schedule(5.0) == pytest.approx(0.945, abs=1e-12)
    assert schedule(2.5) == pytest.approx(cosine_momentum(2.5, 0.9, 0.99, 10), abs=1e-12)


@given(
    base=st.floats(0.0, 1.0),
    gap=st.floats(0.0, 1.0),
    total=totals,
    a=st.floats(-10.0, 600.0),
    b=st.floats(-10.0, 600.0),
)
def test_is_non_decreasing_when_final_is_at_least_base(
    base: float, gap: float, total: float, a: float, b: float
) -> None:
    final = base + gap * (1.0 - base)
    schedule = CosineMomentumSchedule(base=base, final=final, total=total)
    lo, hi = min(a, b), max(a, b)
    assert schedule(lo) <= schedule(hi) + 1e-12


@given(base=momenta, final=momenta, total=totals, beyond=st.floats(0.0, 1e6))
def test_progress_outside_the_range_is_clamped(
    base: float, final: float, total: float, beyond: float
) -> None:
    schedule = CosineMomentumSchedule(base=base, final=final, total=total)
    assert schedule(-beyond) == pytest.approx(base, abs=1e-12)
    assert schedule(total + beyond) == pytest.approx(final, abs=1e-12)


def test_schedule_is_called_with_the_progress_and_returns_a_python_float() -> None:
    assert type(CosineMomentumSchedule()(3)) is float


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"base": -0.1}, "base"),
        ({"base": 1.5}, "base"),
        ({"final": -0.01}, "final"),
        ({"final": 1.01}, "final"),
        ({"total": 0}, "total"),
        ({"total": -5}, "total"),
    ],
)
def test_invalid_schedule_arguments_raise(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        CosineMomentumSchedule(**kwargs)


def test_nan_progress_raises() -> None:
    with pytest.raises(ValueError, match="progress"):
        CosineMomentumSchedule()(float("nan"))


# ---------------------------------------------------------------------------- encoder


def make_online(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(4, 6), nn.BatchNorm1d(6), nn.ReLU(), nn.Linear(6, 3))


def perturb_(module: nn.Module, seed: int) -> None:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=generator))


def test_target_is_an_equal_but_separate_copy() -> None:
    online = make_online()
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    online_params = dict(online.named_parameters())
    for name, p in encoder.target.named_parameters():
        assert torch.equal(p, online_params[name])
        assert p.data_ptr() != online_params[name].data_ptr()


def test_target_parameters_do_not_require_grad() -> None:
    online = make_online()
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    assert all(not p.requires_grad for p in encoder.target.parameters())
    assert all(p.requires_grad for p in online.parameters())
    encoder.update(3.0)
    assert all(not p.requires_grad for p in encoder.target.parameters())


def test_state_dict_holds_only_the_target() -> None:
    online = make_online()
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    keys = list(encoder.state_dict())
    assert keys
    assert all(k.startswith("target.") for k in keys)
    assert {k.removeprefix("target.") for k in keys} == set(online.state_dict())


def test_online_module_is_not_a_submodule() -> None:
    online = make_online()
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    assert all(m is not online for m in encoder.modules())
    target_params = {id(p) for p in encoder.target.parameters()}
    assert {id(p) for p in encoder.parameters()} == target_params


@pytest.mark.parametrize("progress", [0.0, 17.25, 60.0, 120.0, 500.0])
def test_update_is_the_ema_of_every_parameter(progress: float) -> None:
    schedule = CosineMomentumSchedule(base=0.9, final=0.999, total=120)
    online = make_online()
    encoder = MomentumEncoder(online, schedule)
    perturb_(encoder.target, seed=1)  # make the two differ so the EMA is visible
    perturb_(online, seed=2)
    before = {n: p.detach().clone() for n, p in encoder.target.named_parameters()}
    m = encoder.update(progress)
    assert m == pytest.approx(cosine_momentum(progress, 0.9, 0.999, 120), abs=1e-12)
    online_params = dict(online.named_parameters())
    for name, p in encoder.target.named_parameters():
        expected = m * before[name] + (1.0 - m) * online_params[name].detach()
        torch.testing.assert_close(p, expected, rtol=1e-6, atol=1e-6, msg=name)


def test_update_leaves_the_online_module_alone() -> None:
    online = make_online()
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    perturb_(encoder.target, seed=3)
    before = {n: t.clone() for n, t in online.state_dict().items()}
    encoder.update(10.0)
    for name, value in online.state_dict().items():
        assert torch.equal(value, before[name]), name
    assert all(p.grad is None for p in online.parameters())


def test_update_copies_batchnorm_buffers_from_the_online_module() -> None:
    online = make_online()
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    online.train()
    for _ in range(3):
        online(torch.randn(16, 4))
    encoder.update(5.0)
    online_buffers = dict(online.named_buffers())
    target_buffers = dict(encoder.target.named_buffers())
    assert set(target_buffers) == set(online_buffers)
    assert int(target_buffers["1.num_batches_tracked"]) == 3
    for name, value in online_buffers.items():
        assert torch.equal(target_buffers[name], value), name


def test_momentum_one_keeps_the_target_and_zero_copies_the_online() -> None:
    online = make_online()
    frozen = MomentumEncoder(online, CosineMomentumSchedule(base=1.0, final=1.0, total=1))
    follower = MomentumEncoder(online, CosineMomentumSchedule(base=0.0, final=0.0, total=1))
    keep = {n: p.clone() for n, p in frozen.target.named_parameters()}
    perturb_(online, seed=4)
    frozen.update(0.5)
    follower.update(0.5)
    online_params = dict(online.named_parameters())
    for name, p in frozen.target.named_parameters():
        assert torch.equal(p, keep[name]), name
    for name, p in follower.target.named_parameters():
        torch.testing.assert_close(p, online_params[name].detach(), rtol=0, atol=0, msg=name)


def test_forward_runs_the_target_without_grad() -> None:
    torch.manual_seed(0)
    online = nn.Sequential(nn.Linear(4, 5), nn.Tanh(), nn.Linear(5, 2))
    encoder = MomentumEncoder(online, CosineMomentumSchedule())
    perturb_(encoder.target, seed=5)
    x = torch.randn(7, 4, requires_grad=True)
    out = encoder(x)
    assert not out.requires_grad
    with torch.no_grad():
        expected = encoder.target(x)
    torch.testing.assert_close(out, expected)
    assert not torch.allclose(out, online(x).detach())  # it is the target, not the online net


def test_forward_passes_keyword_arguments_through() -> None:
    class Scaled(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.linear = nn.Linear(3, 3)

        def forward(self, x: torch.Tensor, *, scale: float = 1.0) -> torch.Tensor:
            return self.linear(x) * scale

    encoder = MomentumEncoder(Scaled(), CosineMomentumSchedule())
    x = torch.randn(2, 3)
    torch.testing.assert_close(encoder(x, scale=3.0), 3.0 * encoder(x))


@pytest.mark.parametrize("change", ["shape", "meta"])
def test_an_update_after_the_online_module_changed_raises_and_changes_nothing(change: str) -> None:
    online = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
    key_encoder = MomentumEncoder(online, CosineMomentumSchedule(total=10))
    before = {name: value.clone() for name, value in key_encoder.state_dict().items()}
    if change == "shape":
        online[1].weight = torch.nn.Parameter(torch.zeros(5, 4))
    else:
        online.to("meta")
    with pytest.raises(RuntimeError, match="the online module changed"):
        key_encoder.update(0.5)
    for name, value in key_encoder.state_dict().items():
        assert torch.equal(value, before[name]), name
