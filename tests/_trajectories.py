"""Trajectories the attribute tests share: float64 tensors, straight lines, circles, rotations
and random-walk tracks with random validity masks."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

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
