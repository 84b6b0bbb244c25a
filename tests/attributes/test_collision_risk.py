"""Collision risk (eq. 2): hand-computed scenarios, a literal per-triple float64 loop oracle on
random scenes, invariance properties, and the finite-difference velocities it uses."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import pytest
import torch
from _trajectories import (
    EXACT,
    F32,
    F64,
    TIGHT,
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
    collision_risk,
)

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


def test_velocities_are_backward_differences_with_a_forward_one_at_the_first_step() -> None:
    """v_t = (c_t - c_{t-1}) / dt, and v_0 = (c_1 - c_0) / dt (SAIL's finite differences)."""
    from longtail_contrast.attributes import finite_difference_velocity

    x = torch.tensor([0.0, 1.0, 3.0, 6.0])
    positions = torch.stack([x, 2 * x], dim=-1).unsqueeze(0)  # (1, 4, 2)
    velocity, valid = finite_difference_velocity(positions, torch.ones(1, 4, dtype=torch.bool), 0.5)
    assert velocity[0, :, 0].tolist() == [2.0, 2.0, 4.0, 6.0]
    assert velocity[0, :, 1].tolist() == [4.0, 4.0, 8.0, 12.0]
    assert valid.all()
