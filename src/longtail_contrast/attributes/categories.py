r"""Driving-state categories for the per-category long-tail tables.

Each trajectory gets one category from its longitudinal acceleration, its
lateral offset from the initial heading line and its total heading change.
The default thresholds are round values in the range that naturalistic-
driving studies use to flag harsh events: longitudinal decelerations of about
0.3 g (≈ 3 m/s²) mark hard braking, accelerations of about 0.2 g (≈ 2 m/s²)
harsh acceleration; a lateral move of more than half a typical 3.5 m lane
width with little heading change is a lane change, and a heading change of
45° or more within the horizon is a sharp turn. They are overridable; for
pedestrians (ETH/UCY) use smaller ones.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from ..checks import check_dt, check_non_negative, check_positions, check_valid, compute_dtype
from ._kinematics import motion, wrap_angle

__all__ = ["CategoryThresholds", "StateCategory", "state_category"]


class StateCategory(enum.IntEnum):
    """The driving-state category of a trajectory."""

    NORMAL = 0
    ABRUPT_ACCELERATION = 1
    ABRUPT_DECELERATION = 2
    ABRUPT_LANE_CHANGE = 3
    HIGH_CURVATURE_TURN = 4


@dataclass(frozen=True, kw_only=True)
class CategoryThresholds:
    """Thresholds of `state_category` (SI units).

    Attributes
    ----------
    max_deceleration : float
        m/s² (positive): a longitudinal acceleration at or below ``-max_deceleration``
        is abrupt deceleration (3.0 ≈ 0.3 g).
    max_acceleration : float
        m/s²: a longitudinal acceleration at or above it is abrupt acceleration (2.0 ≈ 0.2 g).
    lane_change_offset : float
        m: lateral displacement from the initial heading line that makes a lane
        change (2.5, most of a 3.5 m lane).
    lane_change_max_heading : float
        rad: the total heading change must stay below it for a lane change (0.35 ≈ 20°),
        which tells a lane change from a turn.
    turn_heading_change : float
        rad: total absolute heading change of a high-curvature turn (0.785 ≈ 45°).
    min_speed : float
        m/s: headings of slower steps are ignored (0.5).
    """

    max_deceleration: float = 3.0
    max_acceleration: float = 2.0
    lane_change_offset: float = 2.5
    lane_change_max_heading: float = 0.35
    turn_heading_change: float = 0.785
    min_speed: float = 0.5

    def __post_init__(self) -> None:
        units = {"lane_change_max_heading": " rad", "turn_heading_change": " rad"}
        for field in fields(self):
            value = check_non_negative(
                field.name, getattr(self, field.name), units.get(field.name, "")
            )
            object.__setattr__(self, field.name, value)


def state_category(
    pos: Tensor,
    dt: float,
    valid: Tensor | None = None,
    thresholds: CategoryThresholds = CategoryThresholds(),
) -> Tensor:
    r"""Categorise each trajectory (precedence: deceleration, acceleration, turn, lane change).

    With $v_t = (c_{t+1} - c_t)/\Delta t$, speed $s_t = \|v_t\|$, longitudinal
    acceleration $a_t = (s_{t+1} - s_t)/\Delta t$, heading $\theta_t$ of the
    moving steps, total heading change
    $\Delta\theta = \sum \operatorname{wrap}(\theta_{t'} - \theta_t)$ over consecutive
    moving steps $t < t'$ and lateral offset $\ell = \max_t |(c_t - c_0) \times e_{\theta_0}|$:

    * ``ABRUPT_DECELERATION`` if $\min_t a_t \le -a_{dec}$;
    * else ``ABRUPT_ACCELERATION`` if $\max_t a_t \ge a_{acc}$;
    * else ``HIGH_CURVATURE_TURN`` if $|\Delta\theta| \ge \Delta\theta_{turn}$;
    * else ``ABRUPT_LANE_CHANGE`` if $\ell \ge \ell_{lc}$ and $|\Delta\theta| < \Delta\theta_{lc}$;
    * else ``NORMAL``.

    Parameters
    ----------
    pos : Tensor
        ``(N, T, 2)`` positions, metres.
    dt : float
        Seconds between steps.
    valid : Tensor, optional
        ``(N, T)`` bool.
    thresholds : CategoryThresholds
        The thresholds above.

    Returns
    -------
    Tensor
        ``(N,)`` int64 `StateCategory` values.
    """
    check_positions("pos", pos, "(N, T, 2)", 3)
    dt = check_dt(dt)
    if not isinstance(thresholds, CategoryThresholds):
        raise TypeError(
            f"thresholds must be a CategoryThresholds, got {type(thresholds).__name__} (for "
            "some values changed: CategoryThresholds(min_speed=1.0, ...))"
        )
    n, steps, _ = pos.shape
    valid = check_valid("valid", valid, (n, steps), pos.device)
    pos = pos.to(compute_dtype(pos))
    category = torch.full((n,), int(StateCategory.NORMAL), dtype=torch.long, device=pos.device)
    if steps < 3 or n == 0:
        return category

    kinematics = motion(pos, valid, dt, thresholds.min_speed)
    acceleration = (kinematics.speed[:, 1:] - kinematics.speed[:, :-1]) / dt
    acceleration_valid = kinematics.velocity_valid[:, 1:] & kinematics.velocity_valid[:, :-1]
    inf = torch.tensor(float("inf"), dtype=pos.dtype, device=pos.device)
    min_acceleration = torch.where(acceleration_valid, acceleration, inf).amin(dim=1)
    max_acceleration = torch.where(acceleration_valid, acceleration, -inf).amax(dim=1)
    moving, heading = kinematics.moving, kinematics.heading
    # turn between consecutive *moving* steps, so a turn made unobserved or while too
    # slow for a heading still counts
    step_index = torch.arange(moving.shape[1], device=pos.device).expand_as(moving)
    last_moving = torch.where(moving, step_index, -1).cummax(dim=1).values
    previous = torch.cat([last_moving.new_full((n, 1), -1), last_moving[:, :-1]], dim=1)
    previous_heading = heading.gather(1, previous.clamp(min=0))
    turns = torch.where(moving & (previous >= 0), wrap_angle(heading - previous_heading), 0.0)
    heading_change = turns.sum(dim=1).abs()
    first_moving = (moving * torch.arange(moving.shape[1], 0, -1, device=pos.device)).argmax(dim=1)
    rows = torch.arange(n, device=pos.device)
    initial_heading = heading[rows, first_moving]
    first_valid = (valid * torch.arange(steps, 0, -1, device=pos.device)).argmax(dim=1)
    offset = pos - pos[rows, first_valid].unsqueeze(1)
    lateral = (
        -torch.sin(initial_heading).unsqueeze(1) * offset[..., 0]
        + torch.cos(initial_heading).unsqueeze(1) * offset[..., 1]
    )
    has_heading = moving.any(dim=1)
    max_lateral = torch.where(valid & has_heading.unsqueeze(1), lateral.abs(), 0.0).amax(dim=1)

    lane_change = (max_lateral >= thresholds.lane_change_offset) & (
        heading_change < thresholds.lane_change_max_heading
    )
    rules = (  # lowest precedence first, so later rules overwrite earlier ones
        (lane_change, StateCategory.ABRUPT_LANE_CHANGE),
        (heading_change >= thresholds.turn_heading_change, StateCategory.HIGH_CURVATURE_TURN),
        (max_acceleration >= thresholds.max_acceleration, StateCategory.ABRUPT_ACCELERATION),
        (min_acceleration <= -thresholds.max_deceleration, StateCategory.ABRUPT_DECELERATION),
    )
    for condition, value in rules:
        category = torch.where(condition, int(value), category)
    return category
