"""Shape and value checks shared by the attribute functions."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .._checks import check_features


def check_positions(name: str, x: Tensor, shape: str, ndim: int) -> None:
    """A finite floating tensor of rank ``ndim`` whose last dimension is 2 (x, y)."""
    check_features(name, x, shape, ndim)
    if x.shape[-1] != 2:
        raise ValueError(f"{name} must be {shape} with a last dimension of 2, got {tuple(x.shape)}")


def check_valid(
    name: str, valid: Tensor | None, shape: tuple[int, ...], device: torch.device
) -> Tensor:
    """A bool mask of ``shape`` (True = valid); ``None`` means everything is valid."""
    if valid is None:
        return torch.ones(shape, dtype=torch.bool, device=device)
    if not isinstance(valid, Tensor) or valid.dtype != torch.bool:
        got = valid.dtype if isinstance(valid, Tensor) else type(valid).__name__
        raise TypeError(f"{name} must be a bool tensor of shape {shape}, got {got}")
    if tuple(valid.shape) != tuple(shape):
        raise ValueError(f"{name} must be {tuple(shape)}, got {tuple(valid.shape)}")
    return valid


def check_dt(dt: float) -> float:
    """The time step in seconds, a finite number > 0."""
    dt = float(dt)
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number of seconds > 0, got {dt}")
    return dt


def working_dtype(x: Tensor) -> torch.dtype:
    """float64 stays float64; everything else is computed in float32."""
    return torch.float64 if x.dtype == torch.float64 else torch.float32
