"""State categories (paper §"Long-tail Evaluation Subsets"): hand-made trajectories of each
behaviour, the precedence between them, custom thresholds and padding."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from _trajectories import (
    F64,
    rotate,
    t64,
)
from torch import Tensor

from longtail_contrast.attributes import (
    CategoryThresholds,
    StateCategory,
    state_category,
)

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
