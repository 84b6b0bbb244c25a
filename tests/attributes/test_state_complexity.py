"""State complexity (eq. 3): jerk and yaw rate by hand and against a literal float64 loop oracle,
the smoothing window, and invariance properties."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from _trajectories import (
    EXACT,
    F32,
    F64,
    TIGHT,
    circle,
    line,
    random_mask,
    random_tracks,
    rotate,
    scalar,
    t64,
)
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor

from longtail_contrast.attributes import (
    StateComponents,
    state_complexity,
    state_components,
)


def _wrap(angle: float) -> float:
    return math.remainder(angle, 2 * math.pi)


def state_oracle(
    pos: Tensor, dt: float, valid: Tensor | None = None, min_speed: float = 0.5
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(max_jerk, max_yaw_rate, jerk_valid, yaw_rate_valid) by loops, raw differences."""
    pos = pos.double()
    n_samples, steps = pos.shape[:2]
    if valid is None:
        valid = torch.ones(n_samples, steps, dtype=torch.bool)
    jerk = torch.zeros(n_samples, dtype=F64)
    yaw = torch.zeros(n_samples, dtype=F64)
    jerk_ok = torch.zeros(n_samples, dtype=torch.bool)
    yaw_ok = torch.zeros(n_samples, dtype=torch.bool)
    for n in range(n_samples):
        c, ok = pos[n], valid[n]
        for t in range(steps - 3):
            if all(bool(ok[t + i]) for i in range(4)):
                j = (c[t + 3] - 3 * c[t + 2] + 3 * c[t + 1] - c[t]) / dt**3
                jerk[n] = max(float(jerk[n]), float(torch.linalg.vector_norm(j)))
                jerk_ok[n] = True
        for t in range(steps - 2):
            if not (ok[t] and ok[t + 1] and ok[t + 2]):
                continue
            v0 = (c[t + 1] - c[t]) / dt
            v1 = (c[t + 2] - c[t + 1]) / dt
            if min(float(v0.norm()), float(v1.norm())) < min_speed:
                continue
            h0 = math.atan2(float(v0[1]), float(v0[0]))
            h1 = math.atan2(float(v1[1]), float(v1[0]))
            yaw[n] = max(float(yaw[n]), abs(_wrap(h1 - h0)) / dt)
            yaw_ok[n] = True
    return jerk, yaw, jerk_ok, yaw_ok


# ================================================================ state complexity (eq. 3)


def components(pos: Tensor, dt: float, **kw: Any) -> StateComponents:
    out = state_components(pos, dt, **kw)
    assert isinstance(out, StateComponents)
    assert isinstance(out, tuple)
    return out


def test_constant_velocity_line_has_zero_jerk_and_zero_yaw_rate() -> None:
    dt = 0.1
    pos = torch.stack(
        [line((1.0, 2.0), (10.0, 0.0), 30, dt), line((-5.0, 3.0), (3.0, -4.0), 30, dt)]
    )
    out = components(pos, dt)
    torch.testing.assert_close(out.max_jerk, torch.zeros(2, dtype=F64), rtol=0, atol=1e-9)
    torch.testing.assert_close(out.max_yaw_rate, torch.zeros(2, dtype=F64), rtol=0, atol=1e-9)
    assert out.jerk_valid.dtype == torch.bool and out.yaw_rate_valid.dtype == torch.bool
    assert out.jerk_valid.tolist() == [True, True]
    assert out.yaw_rate_valid.tolist() == [True, True]
    y = state_complexity(pos, dt)
    assert y.shape == (2,) and y.dtype == F64
    torch.testing.assert_close(y, torch.zeros(2, dtype=F64), rtol=0, atol=1e-9)


def test_circle_at_constant_speed_has_yaw_rate_v_over_r() -> None:
    dt, radius, speed = 0.01, 10.0, 5.0
    omega = speed / radius
    pos = torch.stack(
        [
            circle(radius, omega, 0.3, 200, dt),  # counter-clockwise
            circle(radius, -omega, 2.0, 200, dt, centre=(40.0, -7.0)),  # clockwise
        ]
    )
    out = components(pos, dt)
    torch.testing.assert_close(out.max_yaw_rate, t64([omega, omega]), rtol=1e-6, atol=1e-6)
    # third difference of r e^{i w t}: |(e^{i w dt} - 1)^3| r / dt^3 = r (2 sin(w dt / 2))^3 / dt^3
    jerk = radius * (2 * math.sin(omega * dt / 2)) ** 3 / dt**3
    assert jerk == pytest.approx(speed * omega**2, rel=1e-4)
    torch.testing.assert_close(out.max_jerk, t64([jerk, jerk]), rtol=1e-6, atol=1e-6)
    # eq. (3) weighting
    y = state_complexity(pos, dt, alpha=2.0, beta=3.0)
    torch.testing.assert_close(y, 2.0 * out.max_jerk + 3.0 * out.max_yaw_rate, **TIGHT)
    torch.testing.assert_close(y, t64([2 * jerk + 3 * omega] * 2), rtol=1e-6, atol=1e-6)


def test_heading_crossing_plus_minus_pi_has_no_spike() -> None:
    dt, radius, omega = 0.1, 20.0, 0.2
    # counter-clockwise through the top of the circle: heading goes pi - 0.3 -> pi + 0.3
    ccw = circle(radius, omega, math.pi / 2 - 0.3, 31, dt)
    # clockwise through the bottom: heading goes -pi + 0.3 -> -pi - 0.3 (also through -x)
    cw = circle(radius, -omega, 3 * math.pi / 2 + 0.3, 31, dt)
    pos = torch.stack([ccw, cw])
    velocity = pos[:, 1:] - pos[:, :-1]
    assert bool((velocity[..., 0] < 0).all())  # moving along -x the whole time
    assert bool((velocity[:, 0, 1] * velocity[:, -1, 1] < 0).all())  # y-velocity flips sign
    out = components(pos, dt)
    torch.testing.assert_close(out.max_yaw_rate, t64([omega, omega]), rtol=1e-9, atol=1e-9)


def test_hand_computed_l_shaped_path() -> None:
    # dt=1, speed 1: headings 0, 0, pi/2, pi/2 -> max yaw rate pi/2;
    # third differences (-1, 1) and (1, -1) -> max jerk sqrt(2)
    pos = t64([[[0, 0], [1, 0], [2, 0], [2, 1], [2, 2]]])
    out = components(pos, 1.0)
    torch.testing.assert_close(out.max_jerk, t64([math.sqrt(2)]), **EXACT)
    torch.testing.assert_close(out.max_yaw_rate, t64([math.pi / 2]), **EXACT)
    y = state_complexity(pos, 1.0, alpha=2.0, beta=3.0)
    torch.testing.assert_close(y, t64([2 * math.sqrt(2) + 3 * math.pi / 2]), **EXACT)
    # the default weights are 1 and 1
    torch.testing.assert_close(state_complexity(pos, 1.0), t64([math.sqrt(2) + math.pi / 2]))
    # with dt = 0.5 on the same points: jerk x8, yaw rate x2 (speeds are 2 >= 0.5)
    out = components(pos, 0.5)
    torch.testing.assert_close(out.max_jerk, t64([8 * math.sqrt(2)]), **EXACT)
    torch.testing.assert_close(out.max_yaw_rate, t64([math.pi]), **EXACT)


def test_jerk_of_a_cubic_uses_only_the_valid_window() -> None:
    # x = (t dt)^3 has jerk 6 for any dt; only t = 2..5 are valid, the rest is zero padding.
    dt = 0.5
    times = torch.arange(8, dtype=F64) * dt
    pos = torch.stack([times**3, torch.zeros(8, dtype=F64)], dim=1)
    valid = torch.zeros(8, dtype=torch.bool)
    valid[2:6] = True
    pos = pos * valid[:, None]
    out = components(pos[None], dt, valid=valid[None])
    assert out.jerk_valid.tolist() == [True]
    torch.testing.assert_close(out.max_jerk, t64([6.0]), **TIGHT)


def test_fewer_than_four_consecutive_valid_points_give_no_jerk() -> None:
    dt = 0.1
    short = circle(5.0, 1.0, 0.0, 3, dt)  # T = 3
    out = components(short[None], dt)
    assert out.jerk_valid.tolist() == [False]
    assert scalar(out.max_jerk) == 0.0
    assert out.yaw_rate_valid.tolist() == [True]  # 3 points still give one yaw rate
    # T = 8 but never 4 consecutive valid points (zero padding where invalid)
    pos = circle(5.0, 1.0, 0.0, 8, dt)
    valid = torch.tensor([True, True, True, False, True, True, True, False])
    pos = pos * valid[:, None]
    out = components(pos[None], dt, valid=valid[None])
    assert out.jerk_valid.tolist() == [False]
    assert scalar(out.max_jerk) == 0.0
    assert not bool(torch.isnan(out.max_jerk).any() | torch.isnan(out.max_yaw_rate).any())
    # the yaw-rate term still counts: the total is beta * yaw rate
    y = state_complexity(pos[None], dt, valid=valid[None], alpha=7.0, beta=2.0)
    torch.testing.assert_close(y, 2.0 * out.max_yaw_rate, **EXACT)
    torch.testing.assert_close(out.max_yaw_rate, t64([1.0]), rtol=1e-9, atol=1e-9)


def test_nothing_valid_is_zero_not_nan() -> None:
    pos = torch.zeros(2, 6, 2, dtype=F64)
    valid = torch.zeros(2, 6, dtype=torch.bool)
    out = components(pos, 0.1, valid=valid)
    assert out.max_jerk.tolist() == [0.0, 0.0]
    assert out.max_yaw_rate.tolist() == [0.0, 0.0]
    assert out.jerk_valid.tolist() == [False, False]
    assert out.yaw_rate_valid.tolist() == [False, False]
    assert state_complexity(pos, 0.1, valid=valid).tolist() == [0.0, 0.0]
    # T = 1 and T = 2 (no jerk, no yaw rate)
    for steps in (1, 2):
        y = state_complexity(torch.ones(1, steps, 2, dtype=F64), 0.1)
        assert y.tolist() == [0.0]


def test_yaw_rate_is_masked_below_min_speed() -> None:
    dt = 0.1
    g = torch.Generator().manual_seed(5)
    parked = t64([5.0, 5.0]) + 1e-3 * torch.randn(40, 2, generator=g, dtype=F64)
    # speeds are ~0.01 m/s, far below 0.5 m/s: headings are noise and must not count
    out = components(parked[None], dt)
    assert scalar(out.max_yaw_rate) == 0.0
    assert out.yaw_rate_valid.tolist() == [False]
    y = state_complexity(parked[None], dt, alpha=0.0)
    assert y.tolist() == [0.0]
    # without the mask the jitter gives a huge yaw rate
    loose = components(parked[None], dt, min_speed=0.0)
    assert scalar(loose.max_yaw_rate) > 1.0
    assert loose.yaw_rate_valid.tolist() == [True]


def test_min_speed_masks_per_step() -> None:
    # dt=1: speeds 1, 1, 0.2, 0.2, 1 ... the 90 degree turn happens between slow steps only
    pos = t64([[[0, 0], [1, 0], [2, 0], [2, 0.2], [2, 0.4], [3, 0.4]]])
    out = components(pos, 1.0)  # min_speed = 0.5: yaw rates next to the slow steps are masked
    assert scalar(out.max_yaw_rate) == 0.0
    assert out.yaw_rate_valid.tolist() == [True]  # (1,0) -> (1,0) at t=0 is defined: 0
    out = components(pos, 1.0, min_speed=0.1)
    torch.testing.assert_close(out.max_yaw_rate, t64([math.pi / 2]), **EXACT)


@given(st.integers(0, 2**31 - 1), st.integers(1, 3), st.integers(1, 10))
def test_state_components_match_the_loop_oracle(seed: int, n: int, steps: int) -> None:
    g = torch.Generator().manual_seed(seed)
    dt = [0.1, 0.4, 0.5][seed % 3]
    pos = random_tracks(g, (n,), steps, dt)
    # slow samples exercise the speed mask
    pos = pos * (0.2 if seed % 4 == 0 else 1.0)
    valid = random_mask(g, (n, steps), [0.0, 0.2, 0.4][seed % 3])
    pos = pos * valid[..., None]
    out = components(pos, dt, valid=valid)
    jerk, yaw, jerk_ok, yaw_ok = state_oracle(pos, dt, valid)
    torch.testing.assert_close(out.max_jerk, jerk, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(out.max_yaw_rate, yaw, rtol=1e-9, atol=1e-9)
    assert out.jerk_valid.tolist() == jerk_ok.tolist()
    assert out.yaw_rate_valid.tolist() == yaw_ok.tolist()
    y = state_complexity(pos, dt, valid, alpha=0.3, beta=1.7)
    torch.testing.assert_close(y, 0.3 * jerk + 1.7 * yaw, rtol=1e-9, atol=1e-9)


def test_state_complexity_float32_close_to_float64() -> None:
    g = torch.Generator().manual_seed(6)
    pos = random_tracks(g, (30,), 12, 0.5)
    valid = random_mask(g, (30, 12), 0.1)
    ref = state_complexity(pos, 0.5, valid)
    out = state_complexity(pos.float(), 0.5, valid)
    assert out.dtype == F32
    torch.testing.assert_close(out.double(), ref, rtol=1e-4, atol=1e-3)


# ---------------------------------------------------------------------------- smoothing


def test_smoothing_reduces_the_jerk_of_a_noisy_straight_line_a_lot() -> None:
    dt, steps = 0.1, 60
    g = torch.Generator().manual_seed(7)
    clean = line((0.0, 0.0), (10.0, 0.0), steps, dt)
    noisy = clean[None] + 0.05 * torch.randn(20, steps, 2, generator=g, dtype=F64)
    raw = components(noisy, dt).max_jerk
    smooth = components(noisy, dt, smoothing=15).max_jerk
    assert bool(torch.isfinite(smooth).all())
    # raw third differences of 5 cm noise at 10 Hz are ~10^2 m/s^3; smoothing cuts that a lot
    assert float(smooth.mean()) < 0.4 * float(raw.mean()), (smooth.mean(), raw.mean())
    assert bool((smooth < raw).all())


@pytest.mark.parametrize("window", [5, 7, 11])
def test_smoothing_keeps_a_constant_velocity_line_at_zero_jerk(window: int) -> None:
    dt = 0.1
    pos = torch.stack(
        [line((1.0, 2.0), (10.0, 0.0), 30, dt), line((-5.0, 3.0), (3.0, -4.0), 30, dt)]
    )
    out = components(pos, dt, smoothing=window)
    torch.testing.assert_close(out.max_jerk, torch.zeros(2, dtype=F64), rtol=0, atol=1e-6)
    torch.testing.assert_close(out.max_yaw_rate, torch.zeros(2, dtype=F64), rtol=0, atol=1e-6)
    y = state_complexity(pos, dt, smoothing=window)
    torch.testing.assert_close(y, torch.zeros(2, dtype=F64), rtol=0, atol=1e-6)


def test_smoothing_never_gives_nan_with_masks_and_short_runs() -> None:
    g = torch.Generator().manual_seed(8)
    pos = random_tracks(g, (6,), 20, 0.1)
    valid = random_mask(g, (6, 20), 0.3)
    valid[0] = False
    valid[1, :3] = True
    valid[1, 3:] = False
    out = components(pos * valid[..., None], 0.1, valid=valid, smoothing=7)
    for value in out[:2]:
        assert bool(torch.isfinite(value).all())
    assert out.jerk_valid[0].item() is False


# ---------------------------------------------------------------------------- properties


@given(
    st.integers(0, 2**31 - 1),
    st.floats(-math.pi, math.pi),
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
    st.sampled_from([None, 5]),
)
def test_state_complexity_invariant_under_rotation_and_translation(
    seed: int, angle: float, dx: float, dy: float, smoothing: int | None
) -> None:
    g = torch.Generator().manual_seed(seed)
    dt = [0.1, 0.5][seed % 2]
    pos = random_tracks(g, (3,), 12, dt)
    valid = random_mask(g, (3, 12), [0.0, 0.2][seed % 2])
    pos = pos * valid[..., None]
    moved = (rotate(pos, angle) + t64([dx, dy])) * valid[..., None]
    ref = components(pos, dt, valid=valid, smoothing=smoothing)
    out = components(moved, dt, valid=valid, smoothing=smoothing)
    for a, b in zip(out, ref, strict=True):
        if a.dtype == torch.bool:
            assert a.tolist() == b.tolist()
        else:
            scale = 1 + float(b.abs().max())
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6 * scale)
    y_ref = state_complexity(pos, dt, valid, smoothing=smoothing)
    y = state_complexity(moved, dt, valid, smoothing=smoothing)
    torch.testing.assert_close(y, y_ref, rtol=1e-6, atol=1e-6 * (1 + float(y_ref.abs().max())))


@given(st.integers(0, 2**31 - 1), st.floats(0.05, 20.0), st.sampled_from([None, 7]))
def test_jerk_scales_linearly_with_positions(
    seed: int, factor: float, smoothing: int | None
) -> None:
    g = torch.Generator().manual_seed(seed)
    pos = random_tracks(g, (3,), 14, 0.1)
    valid = random_mask(g, (3, 14), 0.15)
    pos = pos * valid[..., None]
    ref = components(pos, 0.1, valid=valid, smoothing=smoothing).max_jerk
    out = components(factor * pos, 0.1, valid=valid, smoothing=smoothing).max_jerk
    torch.testing.assert_close(out, factor * ref, rtol=1e-9, atol=1e-9 * (1 + float(ref.max())))


@given(st.integers(0, 2**31 - 1), st.integers(0, 3), st.integers(0, 3))
def test_state_padding_time_with_invalid_zeros_changes_nothing(
    seed: int, before: int, after: int
) -> None:
    g = torch.Generator().manual_seed(seed)
    pos = random_tracks(g, (3,), 9, 0.5)
    valid = random_mask(g, (3, 9), 0.2)
    pos = pos * valid[..., None]
    padded = torch.cat(
        [torch.zeros(3, before, 2, dtype=F64), pos, torch.zeros(3, after, 2, dtype=F64)], dim=1
    )
    padded_valid = torch.cat(
        [
            torch.zeros(3, before, dtype=torch.bool),
            valid,
            torch.zeros(3, after, dtype=torch.bool),
        ],
        dim=1,
    )
    ref = components(pos, 0.5, valid=valid)
    out = components(padded, 0.5, valid=padded_valid)
    for a, b in zip(out, ref, strict=True):
        assert torch.equal(a, b) if a.dtype == torch.bool else torch.allclose(a, b, 1e-12, 1e-12)
