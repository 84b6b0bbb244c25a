"""Step velocities, speeds and headings shared by the state attributes and categories."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


class Motion(NamedTuple):
    """Per-step kinematics of ``(N, T, 2)`` positions (``T - 1`` steps, ``T - 2`` turns)."""

    velocity: Tensor  # (N, T-1, 2) (c_{t+1} - c_t) / dt
    velocity_valid: Tensor  # (N, T-1) both points valid
    speed: Tensor  # (N, T-1)
    heading: Tensor  # (N, T-1) atan2(v_y, v_x)
    moving: Tensor  # (N, T-1) valid and speed >= min_speed
    turn: Tensor  # (N, T-2) heading differences wrapped to (-pi, pi]
    turn_valid: Tensor  # (N, T-2) both steps moving


def motion(pos: Tensor, valid: Tensor, dt: float, min_speed: float) -> Motion:
    """Kinematics of ``pos`` ``(N, T, 2)`` with ``T >= 2``; headings only count while moving."""
    velocity = (pos[:, 1:] - pos[:, :-1]) / dt
    velocity_valid = valid[:, 1:] & valid[:, :-1]
    speed = torch.linalg.vector_norm(velocity, dim=-1)
    heading = torch.atan2(velocity[..., 1], velocity[..., 0])
    moving = velocity_valid & (speed >= min_speed)
    turn = wrap_angle(heading[:, 1:] - heading[:, :-1])
    return Motion(
        velocity, velocity_valid, speed, heading, moving, turn, moving[:, 1:] & moving[:, :-1]
    )


def wrap_angle(angle: Tensor) -> Tensor:
    """Map angles to (-pi, pi]: a heading difference across +-pi is a small turn, not a spin."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


def last_valid_step(valid: Tensor) -> Tensor:
    """``(..., T)`` bool, ``T >= 1`` → ``(...,)`` int64 index of the last True step of each
    row, ``-1`` for a row without any (``.clamp(min=0)`` to gather from it)."""
    steps = torch.arange(valid.shape[-1], device=valid.device)
    return torch.where(valid, steps, -1).amax(dim=-1)
