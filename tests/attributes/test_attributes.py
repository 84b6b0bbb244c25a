"""Long-tail attributes: prediction error (eq. 1), collision risk (eq. 2), state complexity
(eq. 3) and the state categories (paper §"Multi-dimensional Long-Tail Attributes", §"Long-tail
Evaluation Subsets").

Hand-computed scenarios come first; then literal per-sample loop oracles (written here, in float64,
straight from the formulas) on random scenes; then invariance properties and bad input.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor

from longtail_contrast.attributes import (
    CategoryThresholds,
    StateCategory,
    StateComponents,
    collision_risk,
    prediction_error,
    state_category,
    state_complexity,
    state_components,
)

F64 = torch.float64
F32 = torch.float32
EXACT = {"rtol": 1e-12, "atol": 1e-12}
TIGHT = {"rtol": 1e-9, "atol": 1e-9}


def t64(values: Any) -> Tensor:
    return torch.tensor(values, dtype=F64)


def scalar(x: Tensor) -> float:
    assert x.numel() == 1
    return float(x.reshape(()))


def line(
    start: tuple[float, float], velocity: tuple[float, float], steps: int, dt: float
) -> Tensor:
    """(steps, 2) float64 constant-velocity positions."""
    times = torch.arange(steps, dtype=F64)[:, None] * dt
    return t64(start)[None] + times * t64(velocity)[None]


def circle(
    radius: float, omega: float, phase: float, steps: int, dt: float, centre=(0.0, 0.0)
) -> Tensor:
    """(steps, 2) float64 positions on a circle at angular rate ``omega`` (rad/s) from ``phase``."""
    angle = phase + omega * dt * torch.arange(steps, dtype=F64)
    return t64(centre)[None] + radius * torch.stack([torch.cos(angle), torch.sin(angle)], dim=1)


def rotate(x: Tensor, angle: float) -> Tensor:
    c, s = math.cos(angle), math.sin(angle)
    rotation = torch.tensor([[c, -s], [s, c]], dtype=x.dtype)
    return x @ rotation.T


# ---------------------------------------------------------------------------- oracles


def _fd_velocity(pos: Tensor, valid: Tensor, dt: float) -> tuple[Tensor, Tensor]:
    """Finite-difference velocities of one (T, 2) track as the spec defines them (loops)."""
    steps = pos.shape[0]
    vel = torch.zeros_like(pos)
    ok = torch.zeros(steps, dtype=torch.bool)
    for t in range(steps):
        if t == 0:
            if steps >= 2 and valid[0] and valid[1]:
                vel[0], ok[0] = (pos[1] - pos[0]) / dt, True
        elif valid[t] and valid[t - 1]:
            vel[t], ok[t] = (pos[t] - pos[t - 1]) / dt, True
    return vel, ok


def collision_oracle(
    target: Tensor,
    others: Tensor,
    dt: float,
    target_valid: Tensor | None = None,
    others_valid: Tensor | None = None,
    target_vel: Tensor | None = None,
    others_vel: Tensor | None = None,
    contact: float = 0.5,
) -> Tensor:
    """Eq. (2) with the contact-distance floor, one (n, j, t) triple at a time, in float64."""
    target, others = target.double(), others.double()
    n_samples, n_others, steps = others.shape[:3]
    if target_valid is None:
        target_valid = torch.ones(n_samples, steps, dtype=torch.bool)
    if others_valid is None:
        others_valid = torch.ones(n_samples, n_others, steps, dtype=torch.bool)
    out = torch.zeros(n_samples, dtype=F64)
    for n in range(n_samples):
        if target_vel is None:
            tv, tv_ok = _fd_velocity(target[n], target_valid[n], dt)
        else:
            tv, tv_ok = target_vel[n].double(), target_valid[n]
        best = 0.0
        for j in range(n_others):
            if others_vel is None:
                ov, ov_ok = _fd_velocity(others[n, j], others_valid[n, j], dt)
            else:
                ov, ov_ok = others_vel[n, j].double(), others_valid[n, j]
            for t in range(steps):
                if not (target_valid[n, t] and others_valid[n, j, t] and tv_ok[t] and ov_ok[t]):
                    continue
                dc = others[n, j, t] - target[n, t]
                dv = ov[t] - tv[t]
                closing = max(0.0, -float(dc @ dv))
                dist = max(float(torch.linalg.vector_norm(dc)), contact)
                best = max(best, closing / dist**2)
        out[n] = best
    return out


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


# ---------------------------------------------------------------------------- random scenes


def random_tracks(
    generator: torch.Generator, shape: tuple[int, ...], steps: int, dt: float, spread: float = 30.0
) -> Tensor:
    """Random-walk tracks (*shape, steps, 2) in float64: random start, jittered velocity."""
    start = spread * (2 * torch.rand(*shape, 1, 2, generator=generator, dtype=F64) - 1)
    base = 8 * torch.randn(*shape, 1, 2, generator=generator, dtype=F64)
    vel = base + 3 * torch.randn(*shape, steps, 2, generator=generator, dtype=F64)
    disp = torch.cumsum(vel * dt, dim=-2) - vel[..., :1, :] * dt
    return start + disp


def random_mask(generator: torch.Generator, shape: tuple[int, ...], p_invalid: float) -> Tensor:
    return torch.rand(*shape, generator=generator) >= p_invalid


@dataclasses.dataclass
class Scene:
    target: Tensor
    others: Tensor
    target_valid: Tensor
    others_valid: Tensor
    dt: float

    def risk(self, **kw: Any) -> Tensor:
        return collision_risk(
            self.target, self.others, self.dt, self.target_valid, self.others_valid, **kw
        )


@st.composite
def scenes(draw: Callable, separated: bool = False, max_others: int = 4) -> Scene:
    """Random scenes; ``separated`` keeps every neighbour >= 1 m from the target at every step."""
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 3))
    a = draw(st.integers(0, max_others))
    steps = draw(st.integers(1, 7))
    dt = draw(st.sampled_from([0.1, 0.4, 0.5]))
    p_invalid = draw(st.sampled_from([0.0, 0.2, 0.5]))
    g = torch.Generator().manual_seed(seed)
    target = random_tracks(g, (n,), steps, dt, spread=5.0)
    if separated:
        radius = 1 + 25 * torch.rand(n, a, steps, generator=g, dtype=F64)
        angle = (2 * math.pi) * torch.rand(n, a, steps, generator=g, dtype=F64)
        offset = radius[..., None] * torch.stack([angle.cos(), angle.sin()], dim=-1)
        others = target[:, None] + offset
    else:
        others = random_tracks(g, (n, a), steps, dt)
        # some neighbours start close to the target so the contact floor is exercised
        if a:
            near = torch.rand(n, a, 1, 1, generator=g) < 0.3
            close = target[:, None] + 0.01 * (others - others.mean())
            others = torch.where(near, close, others)
    target_valid = random_mask(g, (n, steps), p_invalid / 2)
    others_valid = random_mask(g, (n, a, steps), p_invalid)
    # padded entries are zeros, as the conventions say
    target = target * target_valid[..., None]
    others = others * others_valid[..., None]
    return Scene(target, others, target_valid, others_valid, dt)


# ================================================================ prediction error (eq. 1)


def test_prediction_error_hand_computed_min_over_modes_at_last_valid_step() -> None:
    gt = t64(
        [
            [[0, 0], [1, 0], [2, 0]],  # all valid: the final step t=2 counts
            [[0, 0], [1, 1], [9, 9]],  # last step invalid: t=1 counts
            [[0, 0], [5, 5], [4, 4]],  # gap in the middle: the last valid step is t=2
            [[7, 7], [7, 7], [7, 7]],  # nothing valid
        ]
    )
    valid = torch.tensor([[1, 1, 1], [1, 1, 0], [1, 0, 1], [0, 0, 0]], dtype=torch.bool)
    pred = torch.zeros(4, 2, 3, 2, dtype=F64)
    pred[0, 0, 2] = t64([5, 4])  # |(3, 4)| = 5
    pred[0, 1, 2] = t64([2, 12])  # 12
    pred[0, 1, 1] = t64([1, 0])  # an exact hit at a step that is not the last: ignored
    pred[1, 0, 1] = t64([4, 5])  # |(3, 4)| = 5
    pred[1, 1, 1] = t64([1, 3])  # 2
    pred[1, 1, 2] = t64([9, 9])  # exact hit at the invalid final step: ignored
    pred[2, 0, 2] = t64([4, 4.5])  # 0.5
    pred[2, 1, 2] = t64([10, 12])  # 10
    pred[3] = 100.0
    out = prediction_error(pred, gt, valid)
    assert out.shape == (4,)
    assert out.dtype == F64
    torch.testing.assert_close(out, t64([5.0, 2.0, 0.5, 0.0]), **EXACT)


def test_prediction_error_all_valid_by_default_and_single_mode() -> None:
    gt = t64([[[0, 0], [3, 4]]])
    pred = t64([[[[100, 100], [0, 0]]]])  # K=1, final displacement |(3, 4)| = 5
    torch.testing.assert_close(prediction_error(pred, gt), t64([5.0]), **EXACT)
    torch.testing.assert_close(prediction_error(pred, gt, None), t64([5.0]), **EXACT)


def test_prediction_error_float32_matches_float64() -> None:
    g = torch.Generator().manual_seed(0)
    pred = 20 * torch.randn(50, 6, 12, 2, generator=g, dtype=F64)
    gt = 20 * torch.randn(50, 12, 2, generator=g, dtype=F64)
    valid = random_mask(g, (50, 12), 0.3)
    ref = prediction_error(pred, gt, valid)
    out = prediction_error(pred.float(), gt.float(), valid)
    assert out.dtype == F32
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-4)
    # oracle: loop over samples
    for n in range(50):
        steps = valid[n].nonzero()
        if len(steps) == 0:
            assert ref[n] == 0
            continue
        t = int(steps[-1])
        expected = min(float((pred[n, k, t] - gt[n, t]).norm()) for k in range(6))
        assert math.isclose(float(ref[n]), expected, rel_tol=1e-12, abs_tol=1e-12)


def test_prediction_error_padding_time_steps_changes_nothing() -> None:
    g = torch.Generator().manual_seed(1)
    pred = torch.randn(8, 3, 5, 2, generator=g, dtype=F64)
    gt = torch.randn(8, 5, 2, generator=g, dtype=F64)
    valid = random_mask(g, (8, 5), 0.3)
    ref = prediction_error(pred, gt, valid)
    pad_pred = torch.cat([pred, torch.zeros(8, 3, 2, 2, dtype=F64)], dim=2)
    pad_gt = torch.cat([gt, torch.zeros(8, 2, 2, dtype=F64)], dim=1)
    pad_valid = torch.cat([valid, torch.zeros(8, 2, dtype=torch.bool)], dim=1)
    torch.testing.assert_close(prediction_error(pad_pred, pad_gt, pad_valid), ref, **EXACT)


# ================================================================ collision risk (eq. 2)


def pair(target: Tensor, other: Tensor) -> tuple[Tensor, Tensor]:
    """One sample with one neighbour: (1, T, 2) and (1, 1, T, 2)."""
    return target[None], other[None, None]


def test_head_on_approach_at_20_m_closing_at_20_m_per_s_is_one_per_second() -> None:
    # dt = 0.5: the target moves +10 m/s, the neighbour -10 m/s; 30 m apart at t=0, 20 m at t=1.
    target, other = pair(t64([[0, 0], [5, 0]]), t64([[30, 0], [25, 0]]))
    out = collision_risk(target, other, 0.5)
    assert out.shape == (1,)
    assert out.dtype == F64
    # t=0: 30 * 20 / 30**2 = 2/3; t=1 (the closest step): 20 * 20 / 20**2 = 1.
    torch.testing.assert_close(out, t64([1.0]), **EXACT)


def test_head_on_seen_up_to_the_closest_moment_is_one_per_second() -> None:
    dt = 0.1
    target = line((0.0, 0.0), (10.0, 0.0), 11, dt)  # +x at 10 m/s
    other = line((40.0, 0.0), (-10.0, 0.0), 11, dt)  # -x at 10 m/s: 40 m -> 20 m apart
    out = collision_risk(*pair(target, other), dt)
    torch.testing.assert_close(out, t64([1.0]), **TIGHT)


def test_parallel_same_speed_is_zero() -> None:
    dt = 0.5
    target = line((0.0, 0.0), (10.0, 0.0), 6, dt)
    other = line((3.0, 3.5), (10.0, 0.0), 6, dt)
    assert scalar(collision_risk(*pair(target, other), dt)) == 0.0


def test_diverging_is_zero() -> None:
    dt = 0.5
    target = line((0.0, 0.0), (10.0, 0.0), 6, dt)
    other = line((-3.0, 1.0), (-5.0, 2.0), 6, dt)  # behind and moving away
    assert scalar(collision_risk(*pair(target, other), dt)) == 0.0


def test_crossing_paths_hand_computed() -> None:
    # dt = 1: target (0,0)->(20,0) at v=(10,0); neighbour (30,-20)->(30,-10) at v=(0,5).
    # t=0: dc=(30,-20), dv=(-10,5): -dc.dv = 400, |dc|^2 = 1300 -> 0.3077
    # t=1: dc=(20,-15): 275 / 625 = 0.44
    # t=2: dc=(10,-10): 150 / 200 = 0.75   <- the max
    target = t64([[0, 0], [10, 0], [20, 0]])
    other = t64([[30, -20], [30, -15], [30, -10]])
    torch.testing.assert_close(collision_risk(*pair(target, other), 1.0), t64([0.75]), **EXACT)
    # the symmetric crossing of two agents at 10 m/s heading for the same point: 1 / (2 - t)
    target = t64([[-20, 0], [-15, 0]])
    other = t64([[0, -20], [0, -15]])
    torch.testing.assert_close(collision_risk(*pair(target, other), 0.5), t64([2.0 / 3.0]), **EXACT)


def test_contact_below_the_floor_uses_the_contact_distance() -> None:
    # dt = 0.5, closing at 20 m/s; at t=1 the gap is 0.25 m < contact 0.5 m:
    # 0.25 * 20 / max(0.25, 0.5)**2 = 20   (without the floor it would be 80)
    target, other = pair(t64([[0, 0], [5, 0]]), t64([[10.25, 0], [5.25, 0]]))
    torch.testing.assert_close(collision_risk(target, other, 0.5), t64([20.0]), **EXACT)
    # a larger contact distance: 0.25 * 20 / 1**2 = 5 (t=0 gives 20 / 10.25 = 1.95)
    torch.testing.assert_close(
        collision_risk(target, other, 0.5, contact_distance=1.0), t64([5.0]), **EXACT
    )


def test_contact_at_distance_zero_is_finite() -> None:
    # at t=1 both are at (5, 0): the numerator -dc.dv is 0 there, so the step gives 0;
    # t=0 gives 10 * 20 / 10**2 = 2.  No 0/0.
    target, other = pair(t64([[0, 0], [5, 0]]), t64([[10, 0], [5, 0]]))
    out = collision_risk(target, other, 0.5)
    assert bool(torch.isfinite(out).all())
    torch.testing.assert_close(out, t64([2.0]), **EXACT)
    # co-located for the whole track, same velocity: 0, not NaN
    target, other = pair(t64([[1, 1], [2, 2]]), t64([[1, 1], [2, 2]]))
    assert scalar(collision_risk(target, other, 0.5)) == 0.0
    # co-located with a closing velocity given explicitly: dc = 0, so -dc.dv = 0
    out = collision_risk(
        target,
        other,
        0.5,
        target_vel=t64([[[1, 0], [1, 0]]]),
        others_vel=t64([[[[-9, 0], [-9, 0]]]]),
    )
    assert scalar(out) == 0.0


def test_contact_floor_against_the_closing_speed_form() -> None:
    # dc = (0.3, 0.1), dv = (-6, 1) given directly, T = 1:  -dc.dv = 1.8 - 0.1 = 1.7
    # |dc| = 0.316 < 0.5, so 1.7 / 0.25 = 6.8
    out = collision_risk(
        t64([[[0, 0]]]),
        t64([[[[0.3, 0.1]]]]),
        0.5,
        target_vel=t64([[[2, 0]]]),
        others_vel=t64([[[[-4, 1]]]]),
    )
    torch.testing.assert_close(out, t64([1.7 / 0.25]), **TIGHT)


def test_no_neighbours_is_zero() -> None:
    target = line((0.0, 0.0), (10.0, 0.0), 5, 0.5)[None].repeat(3, 1, 1)
    out = collision_risk(target, torch.zeros(3, 0, 5, 2, dtype=F64), 0.5)
    assert out.shape == (3,)
    torch.testing.assert_close(out, torch.zeros(3, dtype=F64), **EXACT)


def test_all_neighbours_invalid_is_zero() -> None:
    target, other = pair(t64([[0, 0], [5, 0]]), t64([[10.25, 0], [5.25, 0]]))
    out = collision_risk(target, other, 0.5, others_valid=torch.zeros(1, 1, 2, dtype=torch.bool))
    assert scalar(out) == 0.0
    out = collision_risk(target, other, 0.5, target_valid=torch.zeros(1, 2, dtype=torch.bool))
    assert scalar(out) == 0.0


def test_masked_neighbour_that_would_dominate_is_ignored() -> None:
    dt = 0.5
    target = t64([[0, 0], [5, 0]])
    head_on = t64([[30, 0], [25, 0]])  # 1.0 (the head-on case)
    threat = t64([[10.25, 0], [5.25, 0]])  # 20.0 if it counted
    others = torch.stack([head_on, threat])[None]
    assert scalar(collision_risk(target[None], others, dt)) == pytest.approx(20.0, rel=1e-12)
    valid = torch.tensor([[[True, True], [False, False]]])
    out = collision_risk(target[None], others, dt, others_valid=valid)
    torch.testing.assert_close(out, t64([1.0]), **EXACT)
    # invalid only at the dominating step t=1: its velocity at t=0 needs c_1 too, so it is gone
    valid = torch.tensor([[[True, True], [True, False]]])
    out = collision_risk(target[None], others, dt, others_valid=valid)
    torch.testing.assert_close(out, t64([1.0]), **EXACT)


def test_target_invalid_at_a_step_drops_that_step() -> None:
    # T=3, dt=1; the neighbour closes in, the closest step t=2 has an invalid target position.
    target = t64([[0, 0], [0, 0], [0, 0]])
    other = t64([[8, 0], [6, 0], [0.5, 0]])
    # all valid: t=0: v0=(c1-c0)=(-2,0): 8*2/64=0.25; t=1: 6*2/36=0.333; t=2: 0.5*5.5/0.25=11
    torch.testing.assert_close(collision_risk(*pair(target, other), 1.0), t64([11.0]), **EXACT)
    tv = torch.tensor([[True, True, False]])
    out = collision_risk(*pair(target, other), 1.0, target_valid=tv)
    torch.testing.assert_close(out, t64([1.0 / 3.0]), **EXACT)


def test_first_step_uses_the_forward_difference() -> None:
    # dt = 1: the neighbour passes the target between t=0 and t=1.
    # t=0: dc=(2,0), v_0=(c_1-c_0)=(-4,0): 8/4 = 2;   t=1: dc=(-2,0), same dv: diverging -> 0
    target = t64([[0, 0], [0, 0]])
    other = t64([[2, 0], [-2, 0]])
    torch.testing.assert_close(collision_risk(*pair(target, other), 1.0), t64([2.0]), **EXACT)


def test_velocity_needs_the_previous_point() -> None:
    # dt = 1, T = 3, the neighbour is invalid at t=0 (zero padding there).  v_1 = c_1 - c_0 is
    # undefined; only t=2 has a velocity, v_2 = c_2 - c_1.
    target = t64([[0, 0], [0, 0], [0, 0]])
    # passes the target between t=1 and t=2: at t=2 it is diverging, so the answer is 0
    # (a forward difference at the first valid step t=1 would give 0.6 * 1.2 / 0.6**2 = 2)
    other = t64([[0, 0], [0.6, 0], [-0.6, 0]])
    valid = torch.tensor([[[False, True, True]]])
    assert scalar(collision_risk(*pair(target, other), 1.0, others_valid=valid)) == 0.0
    # target parked at (10, 0); the neighbour at (8, 0) then (7, 0) moves away from it.
    # Differencing against the zero padding would give v_1 = (8, 0): dc=(-2,0) -> 16 / 4 = 4
    target = t64([[10, 0], [10, 0], [10, 0]])
    other = t64([[0, 0], [8, 0], [7, 0]])
    assert scalar(collision_risk(*pair(target, other), 1.0, others_valid=valid)) == 0.0
    # a neighbour valid at a single step has no velocity at all: 0
    target = t64([[0, 0], [0, 0], [0, 0]])
    other = t64([[50, 0], [0.6, 0], [50, 0]])
    valid = torch.tensor([[[False, True, False]]])
    assert scalar(collision_risk(*pair(target, other), 1.0, others_valid=valid)) == 0.0
    # the same neighbour with c_0 valid too: v_1 = (0.6 - 50) / 1 -> 0.6 * 49.4 / 0.6**2
    valid = torch.tensor([[[True, True, False]]])
    out = collision_risk(*pair(target, other), 1.0, others_valid=valid)
    torch.testing.assert_close(out, t64([49.4 / 0.6]), **TIGHT)


def test_single_step_without_velocities_is_zero() -> None:
    out = collision_risk(t64([[[0, 0]]]), t64([[[[1, 0]]]]), 0.5)
    assert scalar(out) == 0.0


def test_given_velocities_are_used_instead_of_finite_differences() -> None:
    # positions never move (finite differences: 0), but the given velocities close at 20 m/s.
    target = t64([[[0, 0], [0, 0]]])
    others = t64([[[[20, 0], [20, 0]]]])
    assert scalar(collision_risk(target, others, 0.5)) == 0.0
    tvel = t64([[[10, 0], [10, 0]]])
    ovel = t64([[[[-10, 0], [-10, 0]]]])
    out = collision_risk(target, others, 0.5, target_vel=tvel, others_vel=ovel)
    torch.testing.assert_close(out, t64([1.0]), **EXACT)
    # and conversely: positions that close, velocities that say "parallel"
    target, other = pair(t64([[0, 0], [5, 0]]), t64([[30, 0], [25, 0]]))
    zero = collision_risk(
        target, other, 0.5, target_vel=torch.zeros(1, 2, 2, dtype=F64),
        others_vel=torch.zeros(1, 1, 2, 2, dtype=F64),
    )  # fmt: skip
    assert scalar(zero) == 0.0


def test_given_velocities_count_where_positions_are_valid() -> None:
    # T = 1 with velocities: the formula applies (dc=(20,0), dv=(-20,0) -> 1)
    out = collision_risk(
        t64([[[0, 0]]]), t64([[[[20, 0]]]]), 0.5,
        target_vel=t64([[[10, 0]]]), others_vel=t64([[[[-10, 0]]]]),
    )  # fmt: skip
    torch.testing.assert_close(out, t64([1.0]), **EXACT)
    # the invalid neighbour step is skipped even though a velocity was given for it
    out = collision_risk(
        t64([[[0, 0], [0, 0]]]), t64([[[[20, 0], [0.5, 0]]]]), 0.5,
        others_valid=torch.tensor([[[True, False]]]),
        target_vel=torch.zeros(1, 2, 2, dtype=F64), others_vel=t64([[[[-20, 0], [-20, 0]]]]),
    )  # fmt: skip
    torch.testing.assert_close(out, t64([1.0]), **EXACT)


def test_max_over_neighbours_and_samples_are_independent() -> None:
    target = t64([[0, 0], [5, 0]])
    head_on = t64([[30, 0], [25, 0]])  # 1.0
    crossing = t64([[20, -20], [20, -15]])  # dc=(15,-15), dv=(-10,10): 300/450 = 2/3
    parallel = t64([[0, 4], [5, 4]])  # 0
    others = torch.stack(
        [torch.stack([crossing, head_on, parallel]), torch.stack([parallel, parallel, crossing])]
    )
    out = collision_risk(torch.stack([target, target]), others, 0.5)
    torch.testing.assert_close(out, t64([1.0, 2.0 / 3.0]), **EXACT)


@given(scenes())
def test_collision_risk_matches_the_loop_oracle(scene: Scene) -> None:
    out = scene.risk()
    assert out.dtype == F64
    assert out.shape == (scene.target.shape[0],)
    assert bool(torch.isfinite(out).all())
    assert bool((out >= 0).all())
    ref = collision_oracle(
        scene.target, scene.others, scene.dt, scene.target_valid, scene.others_valid
    )
    torch.testing.assert_close(out, ref, rtol=1e-9, atol=1e-9)


@given(scenes(), st.sampled_from([0.1, 0.5, 2.0]))
def test_collision_risk_with_given_velocities_matches_the_oracle(
    scene: Scene, contact: float
) -> None:
    g = torch.Generator().manual_seed(scene.others.numel())
    tvel = 10 * torch.randn(scene.target.shape, generator=g, dtype=F64)
    ovel = 10 * torch.randn(scene.others.shape, generator=g, dtype=F64)
    out = scene.risk(target_vel=tvel, others_vel=ovel, contact_distance=contact)
    ref = collision_oracle(
        scene.target, scene.others, scene.dt, scene.target_valid, scene.others_valid,
        tvel, ovel, contact,
    )  # fmt: skip
    torch.testing.assert_close(out, ref, rtol=1e-9, atol=1e-9)


def test_collision_risk_float32_close_to_float64() -> None:
    g = torch.Generator().manual_seed(3)
    target = random_tracks(g, (40,), 9, 0.5, spread=5.0)
    others = random_tracks(g, (40, 6), 9, 0.5)
    tv, ov = random_mask(g, (40, 9), 0.1), random_mask(g, (40, 6, 9), 0.3)
    ref = collision_risk(target, others, 0.5, tv, ov)
    out = collision_risk(target.float(), others.float(), 0.5, tv, ov)
    assert out.dtype == F32
    torch.testing.assert_close(out.double(), ref, rtol=1e-4, atol=1e-4)


def test_collision_risk_does_not_mutate_its_inputs() -> None:
    g = torch.Generator().manual_seed(4)
    target = random_tracks(g, (3,), 5, 0.5)
    others = random_tracks(g, (3, 2), 5, 0.5)
    tv, ov = random_mask(g, (3, 5), 0.2), random_mask(g, (3, 2, 5), 0.2)
    copies = [x.clone() for x in (target, others, tv, ov)]
    collision_risk(target, others, 0.5, tv, ov)
    for x, y in zip((target, others, tv, ov), copies, strict=True):
        assert torch.equal(x, y)


# ---------------------------------------------------------------------------- properties


@given(scenes(), st.floats(-math.pi, math.pi), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_collision_risk_invariant_under_rotation_and_translation(
    scene: Scene, angle: float, dx: float, dy: float
) -> None:
    ref = scene.risk()
    shift = t64([dx, dy])
    target = (rotate(scene.target, angle) + shift) * scene.target_valid[..., None]
    others = (rotate(scene.others, angle) + shift) * scene.others_valid[..., None]
    out = collision_risk(target, others, scene.dt, scene.target_valid, scene.others_valid)
    scale = 1 + float(ref.abs().max()) if ref.numel() else 1.0
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6 * scale)


@given(scenes(separated=True), st.floats(1.0, 50.0))
def test_collision_risk_invariant_under_uniform_scaling(scene: Scene, factor: float) -> None:
    # every valid distance is >= 1 m > contact_distance, so the floor never acts
    ref = scene.risk()
    out = collision_risk(
        factor * scene.target, factor * scene.others, scene.dt, scene.target_valid,
        scene.others_valid,
    )  # fmt: skip
    scale = 1 + float(ref.abs().max())
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6 * scale)


@given(scenes(), st.integers(0, 2**31 - 1))
def test_masking_a_neighbour_never_raises_collision_risk(scene: Scene, seed: int) -> None:
    ref = scene.risk()
    g = torch.Generator().manual_seed(seed)
    drop = random_mask(g, tuple(scene.others_valid.shape), 0.5)  # keep about half the points
    others_valid = scene.others_valid & drop
    out = collision_risk(scene.target, scene.others, scene.dt, scene.target_valid, others_valid)
    assert bool((out <= ref + 1e-12).all()), (out, ref)
    # dropping a whole neighbour
    if scene.others.shape[1]:
        others_valid = scene.others_valid.clone()
        others_valid[:, seed % scene.others.shape[1]] = False
        out = collision_risk(scene.target, scene.others, scene.dt, scene.target_valid, others_valid)
        assert bool((out <= ref + 1e-12).all()), (out, ref)


@given(scenes(), st.integers(1, 3), st.integers(1, 3))
def test_padding_neighbours_and_time_with_invalid_zeros_changes_nothing(
    scene: Scene, extra_others: int, extra_steps: int
) -> None:
    ref = scene.risk()
    n, a, steps = scene.others.shape[:3]
    others = torch.cat([scene.others, torch.zeros(n, extra_others, steps, 2, dtype=F64)], dim=1)
    ov = torch.cat([scene.others_valid, torch.zeros(n, extra_others, steps, dtype=torch.bool)], 1)
    out = collision_risk(scene.target, others, scene.dt, scene.target_valid, ov)
    torch.testing.assert_close(out, ref, **EXACT)
    # extra (invalid, zero) time steps at the end of every track
    target = torch.cat([scene.target, torch.zeros(n, extra_steps, 2, dtype=F64)], dim=1)
    tv = torch.cat([scene.target_valid, torch.zeros(n, extra_steps, dtype=torch.bool)], dim=1)
    others = torch.cat([scene.others, torch.zeros(n, a, extra_steps, 2, dtype=F64)], dim=2)
    ov = torch.cat([scene.others_valid, torch.zeros(n, a, extra_steps, dtype=torch.bool)], dim=2)
    out = collision_risk(target, others, scene.dt, tv, ov)
    torch.testing.assert_close(out, ref, **EXACT)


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


# ================================================================ state categories


DT = 0.1
STEPS = 31  # 3 s at 10 Hz
TIMES = torch.arange(STEPS, dtype=F64) * DT


def straight(distance: Tensor) -> Tensor:
    """Along +x with the given arc length s(t)."""
    return torch.stack([distance, torch.zeros_like(distance)], dim=1)


def arc(distance: Tensor, total_turn: float, left: bool = True) -> Tensor:
    """On a circle whose heading turns by ``total_turn`` over the 3 s at the nominal 10 m/s."""
    radius = 10.0 * TIMES[-1].item() / total_turn
    angle = distance / radius
    y = radius * (1 - torch.cos(angle))
    return torch.stack([radius * torch.sin(angle), y if left else -y], dim=1)


def lane_change(distance: Tensor, offset: float = 3.5) -> Tensor:
    u = TIMES / TIMES[-1]
    return torch.stack([distance, offset * (3 * u**2 - 2 * u**3)], dim=1)


CRUISE = 10.0 * TIMES
BRAKE_5 = 20.0 * TIMES - 2.5 * TIMES**2  # 20 m/s -> 5 m/s at -5 m/s^2
BRAKE_2_5 = 15.0 * TIMES - 1.25 * TIMES**2  # -2.5 m/s^2
ACCEL_3 = 10.0 * TIMES + 1.5 * TIMES**2  # 10 m/s -> 19 m/s at 3 m/s^2
ACCEL_1_5 = 10.0 * TIMES + 0.75 * TIMES**2


def accelerate_then_brake() -> Tensor:
    half = TIMES[-1].item() / 2
    first = 10.0 * TIMES + 1.5 * TIMES**2
    v_mid, s_mid = 10.0 + 3.0 * half, 10.0 * half + 1.5 * half**2
    rest = TIMES - half
    second = s_mid + v_mid * rest - 2.5 * rest**2
    return torch.where(rest > 0, second, first)


CASES: dict[str, tuple[Tensor, StateCategory]] = {
    "constant velocity": (straight(CRUISE), StateCategory.NORMAL),
    "stationary": (torch.zeros(STEPS, 2, dtype=F64) + 3.0, StateCategory.NORMAL),
    "diagonal constant velocity": (
        rotate(straight(CRUISE), 2.5) + t64([4.0, -9.0]),
        StateCategory.NORMAL,
    ),
    "braking 5": (straight(BRAKE_5), StateCategory.ABRUPT_DECELERATION),
    "braking 2.5": (straight(BRAKE_2_5), StateCategory.NORMAL),
    "accelerating 3": (straight(ACCEL_3), StateCategory.ABRUPT_ACCELERATION),
    "accelerating 1.5": (straight(ACCEL_1_5), StateCategory.NORMAL),
    "lane change left": (lane_change(CRUISE), StateCategory.ABRUPT_LANE_CHANGE),
    "lane change right": (lane_change(CRUISE, -3.5), StateCategory.ABRUPT_LANE_CHANGE),
    "rotated lane change": (
        rotate(lane_change(CRUISE), -2.0) + t64([100.0, 50.0]),
        StateCategory.ABRUPT_LANE_CHANGE,
    ),
    "small drift 1 m": (lane_change(CRUISE, 1.0), StateCategory.NORMAL),
    "90 degree left turn": (arc(CRUISE, math.pi / 2), StateCategory.HIGH_CURVATURE_TURN),
    "90 degree right turn": (
        arc(CRUISE, math.pi / 2, left=False),
        StateCategory.HIGH_CURVATURE_TURN,
    ),
    "60 degree turn": (arc(CRUISE, math.pi / 3), StateCategory.HIGH_CURVATURE_TURN),
    "30 degree bend": (arc(CRUISE, math.pi / 6), StateCategory.NORMAL),
    # precedence: deceleration > acceleration > turn > lane change
    "accelerate then brake": (straight(accelerate_then_brake()), StateCategory.ABRUPT_DECELERATION),
    "braking in a turn": (arc(BRAKE_5, math.pi / 2), StateCategory.ABRUPT_DECELERATION),
    "accelerating in a turn": (arc(ACCEL_3, math.pi / 2), StateCategory.ABRUPT_ACCELERATION),
    "braking in a lane change": (lane_change(BRAKE_5), StateCategory.ABRUPT_DECELERATION),
    "accelerating in a lane change": (lane_change(ACCEL_3), StateCategory.ABRUPT_ACCELERATION),
}


def test_category_enum_and_threshold_defaults() -> None:
    assert [int(c) for c in StateCategory] == [0, 1, 2, 3, 4]
    assert StateCategory.NORMAL == 0
    assert StateCategory.ABRUPT_ACCELERATION == 1
    assert StateCategory.ABRUPT_DECELERATION == 2
    assert StateCategory.ABRUPT_LANE_CHANGE == 3
    assert StateCategory.HIGH_CURVATURE_TURN == 4
    th = CategoryThresholds()
    assert th.max_deceleration == 3.0
    assert th.max_acceleration == 2.0
    assert th.lane_change_offset == 2.5
    assert th.lane_change_max_heading == pytest.approx(0.35)
    assert th.turn_heading_change == pytest.approx(0.785, abs=1e-3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        th.max_deceleration = 1.0  # type: ignore[misc]


def test_hand_made_trajectories_sanity() -> None:
    # the fixtures are what their names say
    speed = (straight(BRAKE_5).diff(dim=0).norm(dim=1)) / DT
    torch.testing.assert_close(speed.diff() / DT, torch.full((STEPS - 2,), -5.0, dtype=F64))
    speed = (straight(ACCEL_3).diff(dim=0).norm(dim=1)) / DT
    torch.testing.assert_close(speed.diff() / DT, torch.full((STEPS - 2,), 3.0, dtype=F64))
    v = lane_change(CRUISE).diff(dim=0)
    heading = torch.atan2(v[:, 1], v[:, 0])
    assert float(heading.abs().max()) < 0.2 and float(heading[-1].abs()) < 0.02
    v = arc(CRUISE, math.pi / 2).diff(dim=0)
    heading = torch.atan2(v[:, 1], v[:, 0])
    assert float(heading[-1] - heading[0]) > 1.4


@pytest.mark.parametrize("name", list(CASES))
def test_state_category_of_hand_made_trajectories(name: str) -> None:
    pos, expected = CASES[name]
    out = state_category(pos[None], DT)
    assert out.dtype == torch.int64
    assert out.shape == (1,)
    assert StateCategory(int(out[0])) == expected, name


def test_state_category_batched_and_float32() -> None:
    pos = torch.stack([p for p, _ in CASES.values()])
    expected = [int(c) for _, c in CASES.values()]
    assert state_category(pos, DT).tolist() == expected
    assert state_category(pos.float(), DT).tolist() == expected


def test_custom_thresholds_change_the_category() -> None:
    def category(pos: Tensor, **kw: float) -> StateCategory:
        return StateCategory(
            int(state_category(pos[None], DT, thresholds=CategoryThresholds(**kw)))
        )

    assert category(straight(BRAKE_5), max_deceleration=6.0) == StateCategory.NORMAL
    assert category(straight(BRAKE_2_5), max_deceleration=2.0) == StateCategory.ABRUPT_DECELERATION
    assert category(straight(ACCEL_3), max_acceleration=4.0) == StateCategory.NORMAL
    assert category(straight(ACCEL_1_5), max_acceleration=1.0) == StateCategory.ABRUPT_ACCELERATION
    assert category(lane_change(CRUISE), lane_change_offset=4.0) == StateCategory.NORMAL
    assert category(lane_change(CRUISE, 1.0), lane_change_offset=0.5) == (
        StateCategory.ABRUPT_LANE_CHANGE
    )
    assert category(arc(CRUISE, math.pi / 2), turn_heading_change=2.0) == StateCategory.NORMAL
    assert category(arc(CRUISE, math.pi / 6), turn_heading_change=0.3) == (
        StateCategory.HIGH_CURVATURE_TURN
    )
    # a 30 degree bend moves ~7 m sideways; its final heading (0.5 rad) is too large for a lane
    # change by default, not with a 0.7 rad allowance
    assert category(arc(CRUISE, math.pi / 6), lane_change_max_heading=0.7) == (
        StateCategory.ABRUPT_LANE_CHANGE
    )
    # precedence does not depend on the thresholds' values
    assert category(arc(BRAKE_5, math.pi / 2), turn_heading_change=0.1) == (
        StateCategory.ABRUPT_DECELERATION
    )


def test_state_category_ignores_invalid_padding() -> None:
    # cruising for 2.4 s, then zero padding marked invalid: a naive difference would see a stop
    pos = straight(CRUISE).clone()
    valid = torch.ones(STEPS, dtype=torch.bool)
    valid[25:] = False
    pos[25:] = 0.0
    out = state_category(pos[None], DT, valid=valid[None])
    assert out.tolist() == [int(StateCategory.NORMAL)]
    # and braking stays braking when the tail is padding
    pos = straight(BRAKE_5).clone()
    pos[25:] = 0.0
    out = state_category(pos[None], DT, valid=valid[None])
    assert out.tolist() == [int(StateCategory.ABRUPT_DECELERATION)]
    # nothing valid: normal
    out = state_category(
        torch.zeros(1, STEPS, 2, dtype=F64), DT, valid=torch.zeros(1, STEPS).bool()
    )
    assert out.tolist() == [int(StateCategory.NORMAL)]


def test_heading_change_across_an_unobserved_turn_counts() -> None:
    # +x at 10 m/s for 1 s, unobserved for 1 s while turning, then +y at 10 m/s for 1 s: the
    # final heading differs from the initial one by 90 degrees, so this is a turn (and it can
    # not be a lane change, whose final heading change must stay below 0.35 rad).
    before = straight(CRUISE[:11])  # (0, 0) .. (10, 0)
    after = t64([[10.0 + 20 / math.pi, 20 / math.pi]]) + torch.stack(
        [torch.zeros(10, dtype=F64), CRUISE[1:11]], dim=1
    )
    gap = torch.zeros(STEPS - 21, 2, dtype=F64)
    pos = torch.cat([before, gap, after])
    valid = torch.cat(
        [torch.ones(11, dtype=torch.bool), torch.zeros(STEPS - 21, dtype=torch.bool),
         torch.ones(10, dtype=torch.bool)]
    )  # fmt: skip
    out = state_category(pos[None], DT, valid=valid[None])
    assert StateCategory(int(out[0])) == StateCategory.HIGH_CURVATURE_TURN


def test_heading_change_while_slow_counts() -> None:
    # slow gently (-1 m/s^2) from 5 to 0.3 m/s, turn 90 degrees at 0.3 m/s (below the heading
    # speed of 0.5 m/s), speed up gently: the headings before and after differ by 90 degrees.
    points, x, y, speed, heading = [(0.0, 0.0)], 0.0, 0.0, 5.0, 0.0
    for k in range(200):
        if k < 47:
            speed -= 1.0 * DT
        elif k < 87:
            heading += (math.pi / 2) / 40
        elif speed < 5:
            speed += 1.0 * DT
        x, y = x + speed * DT * math.cos(heading), y + speed * DT * math.sin(heading)
        points.append((x, y))
    pos = t64(points)
    out = StateCategory(int(state_category(pos[None], DT)[0]))
    assert out != StateCategory.ABRUPT_LANE_CHANGE  # the final heading change is 90 degrees
    assert out == StateCategory.HIGH_CURVATURE_TURN


def test_empty_batches_give_empty_results() -> None:
    empty = torch.zeros(0, 6, 2, dtype=F64)
    assert prediction_error(torch.zeros(0, 3, 6, 2, dtype=F64), empty).shape == (0,)
    assert collision_risk(empty, torch.zeros(0, 2, 6, 2, dtype=F64), 0.5).shape == (0,)
    assert state_complexity(empty, 0.5).shape == (0,)
    assert state_category(empty, 0.5).shape == (0,)
    assert state_complexity(torch.zeros(0, 20, 2, dtype=F64), 0.1, smoothing=5).shape == (0,)
    assert components(torch.zeros(0, 20, 2, dtype=F64), 0.1, smoothing=5).max_jerk.shape == (0,)


def test_prediction_error_without_time_steps_is_zero() -> None:
    # T = 0: no sample has a valid step, so every value is the documented 0
    out = prediction_error(torch.zeros(2, 3, 0, 2, dtype=F64), torch.zeros(2, 0, 2, dtype=F64))
    assert out.tolist() == [0.0, 0.0]


# ================================================================ bad input


POS = torch.zeros(2, 4, 2, dtype=F64)
OTHERS = torch.zeros(2, 3, 4, 2, dtype=F64)
PRED = torch.zeros(2, 5, 4, 2, dtype=F64)
NAN_P = POS.clone()
NAN_P[1, 2, 0] = math.nan
INF_O = OTHERS.clone()
INF_O[0, 1, 1, 1] = math.inf
FMASK_T = torch.ones(2, 4)
FMASK_O = torch.ones(2, 3, 4)

VALUE_ERRORS: dict[str, tuple[Callable[[], object], str]] = {
    # collision_risk
    "risk target rank": (lambda: collision_risk(POS[0], OTHERS, 0.5), "target_pos"),
    "risk target last dim": (
        lambda: collision_risk(torch.zeros(2, 4, 3, dtype=F64), OTHERS, 0.5),
        "target_pos",
    ),
    "risk others rank": (lambda: collision_risk(POS, OTHERS[:, 0], 0.5), "others_pos"),
    "risk others last dim": (
        lambda: collision_risk(POS, torch.zeros(2, 3, 4, 3, dtype=F64), 0.5),
        "others_pos",
    ),
    "risk mismatched N": (lambda: collision_risk(POS, OTHERS[:1], 0.5), "others_pos|target_pos"),
    "risk mismatched T": (
        lambda: collision_risk(POS, OTHERS[:, :, :3], 0.5),
        "others_pos|target_pos",
    ),
    "risk NaN target": (lambda: collision_risk(NAN_P, OTHERS, 0.5), "target_pos"),
    "risk inf others": (lambda: collision_risk(POS, INF_O, 0.5), "others_pos"),
    "risk dt zero": (lambda: collision_risk(POS, OTHERS, 0.0), "dt"),
    "risk dt negative": (lambda: collision_risk(POS, OTHERS, -0.5), "dt"),
    "risk dt nan": (lambda: collision_risk(POS, OTHERS, math.nan), "dt"),
    "risk contact zero": (
        lambda: collision_risk(POS, OTHERS, 0.5, contact_distance=0.0),
        "contact_distance",
    ),
    "risk contact negative": (
        lambda: collision_risk(POS, OTHERS, 0.5, contact_distance=-1.0),
        "contact_distance",
    ),
    "risk target_valid shape": (
        lambda: collision_risk(POS, OTHERS, 0.5, target_valid=torch.ones(2, 3, dtype=torch.bool)),
        "target_valid",
    ),
    "risk others_valid shape": (
        lambda: collision_risk(
            POS, OTHERS, 0.5, others_valid=torch.ones(2, 4, 4, dtype=torch.bool)
        ),
        "others_valid",
    ),
    "risk target_vel shape": (
        lambda: collision_risk(POS, OTHERS, 0.5, target_vel=POS[:, :3]),
        "target_vel",
    ),
    "risk others_vel shape": (
        lambda: collision_risk(POS, OTHERS, 0.5, others_vel=OTHERS[:, :2]),
        "others_vel",
    ),
    "risk NaN velocity": (lambda: collision_risk(POS, OTHERS, 0.5, target_vel=NAN_P), "target_vel"),
    # state_complexity / state_components / state_category
    "state rank": (lambda: state_complexity(OTHERS, 0.5), "pos"),
    "state last dim": (lambda: state_complexity(torch.zeros(2, 4, 3, dtype=F64), 0.5), "pos"),
    "state NaN": (lambda: state_complexity(NAN_P, 0.5), "pos"),
    "state dt zero": (lambda: state_complexity(POS, 0.0), "dt"),
    "state dt negative": (lambda: state_complexity(POS, -0.1), "dt"),
    "state valid shape": (
        lambda: state_complexity(POS, 0.5, valid=torch.ones(2, 5, dtype=torch.bool)),
        "valid",
    ),
    "state even window": (lambda: state_complexity(POS, 0.5, smoothing=6), "smoothing"),
    "state window one": (lambda: state_complexity(POS, 0.5, smoothing=1), "smoothing"),
    "state window zero": (lambda: state_complexity(POS, 0.5, smoothing=0), "smoothing"),
    "state window negative": (lambda: state_complexity(POS, 0.5, smoothing=-5), "smoothing"),
    "components dt zero": (lambda: state_components(POS, 0.0), "dt"),
    "components NaN": (lambda: state_components(NAN_P, 0.5), "pos"),
    "category NaN": (lambda: state_category(NAN_P, 0.5), "pos"),
    "category dt zero": (lambda: state_category(POS, 0.0), "dt"),
    "category rank": (lambda: state_category(POS[0], 0.5), "pos"),
    # prediction_error
    "pred rank": (lambda: prediction_error(PRED[:, 0], POS), "pred"),
    "pred last dim": (lambda: prediction_error(torch.zeros(2, 5, 4, 3, dtype=F64), POS), "pred"),
    "pred mismatched N": (lambda: prediction_error(PRED[:1], POS), "pred|gt"),
    "pred mismatched T": (lambda: prediction_error(PRED[:, :, :3], POS), "pred|gt"),
    "pred gt rank": (lambda: prediction_error(PRED, POS[0]), "gt"),
    "pred NaN gt": (lambda: prediction_error(PRED, NAN_P), "gt"),
    "pred NaN pred": (lambda: prediction_error(PRED.clone().fill_(math.nan), POS), "pred"),
    "pred no modes": (lambda: prediction_error(PRED[:, :0], POS), "pred"),
    "state alpha nan": (lambda: state_complexity(POS, 0.5, alpha=math.nan), "alpha"),
    "state beta inf": (lambda: state_complexity(POS, 0.5, beta=math.inf), "beta"),
    "state min_speed nan": (lambda: state_complexity(POS, 0.5, min_speed=math.nan), "min_speed"),
    "state min_speed negative": (lambda: state_complexity(POS, 0.5, min_speed=-1.0), "min_speed"),
    "pred valid shape": (
        lambda: prediction_error(PRED, POS, torch.ones(2, 5, dtype=torch.bool)),
        "valid",
    ),
}

TYPE_ERRORS: dict[str, Callable[[], object]] = {
    "risk float target_valid": lambda: collision_risk(POS, OTHERS, 0.5, target_valid=FMASK_T),
    "risk float others_valid": lambda: collision_risk(POS, OTHERS, 0.5, others_valid=FMASK_O),
    "risk int others_valid": lambda: collision_risk(POS, OTHERS, 0.5, others_valid=FMASK_O.long()),
    "state float valid": lambda: state_complexity(POS, 0.5, valid=FMASK_T),
    "components float valid": lambda: state_components(POS, 0.5, valid=FMASK_T),
    "category float valid": lambda: state_category(POS, 0.5, valid=FMASK_T),
    "pred float valid": lambda: prediction_error(PRED, POS, FMASK_T),
}


@pytest.mark.parametrize("name", list(VALUE_ERRORS))
def test_bad_input_raises_value_error_naming_the_argument(name: str) -> None:
    call, argument = VALUE_ERRORS[name]
    with pytest.raises(ValueError, match=argument):
        call()


@pytest.mark.parametrize("name", list(TYPE_ERRORS))
def test_bad_mask_dtype_raises_type_error(name: str) -> None:
    with pytest.raises(TypeError):
        TYPE_ERRORS[name]()


def test_velocities_are_backward_differences_with_a_forward_one_at_the_first_step() -> None:
    """v_t = (c_t - c_{t-1}) / dt, and v_0 = (c_1 - c_0) / dt (SAIL's finite differences)."""
    from longtail_contrast.attributes import finite_difference_velocity

    x = torch.tensor([0.0, 1.0, 3.0, 6.0])
    positions = torch.stack([x, 2 * x], dim=-1).unsqueeze(0)  # (1, 4, 2)
    velocity, valid = finite_difference_velocity(positions, torch.ones(1, 4, dtype=torch.bool), 0.5)
    assert velocity[0, :, 0].tolist() == [2.0, 2.0, 4.0, 6.0]
    assert velocity[0, :, 1].tolist() == [4.0, 4.0, 8.0, 12.0]
    assert valid.all()
