"""Reference predictions for the long-tail subsets: the prediction error $y_e$ needs a model.

The paper stratifies samples by a baseline's FDE. `constant_velocity` is the built-in
baseline; `load_fde` reads any other model's per-sample minFDE from a file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

__all__ = ["constant_velocity", "load_fde"]


def constant_velocity(
    history: Tensor, future_steps: int, history_valid: Tensor | None = None
) -> Tensor:
    """Extrapolate the last observed step: ``(N, T_obs, 2)`` -> ``(N, 1, future_steps, 2)``.

    The velocity is the last observed displacement per step (zero when the last two
    observed points are not both valid), so the prediction is one mode that keeps it.
    """
    if history.dim() != 3 or history.shape[-1] != 2 or history.shape[1] < 1:
        raise ValueError(f"history must be (N, T_obs >= 1, 2), got {tuple(history.shape)}")
    if int(future_steps) < 1:
        raise ValueError(f"future_steps must be >= 1, got {future_steps}")
    if history.shape[1] == 1:
        step = torch.zeros_like(history[:, 0])
    else:
        step = history[:, -1] - history[:, -2]
        if history_valid is not None:
            step = step * (history_valid[:, -1] & history_valid[:, -2]).unsqueeze(-1)
    ahead = torch.arange(1, int(future_steps) + 1, dtype=history.dtype, device=history.device)
    return (history[:, -1:] + ahead.view(1, -1, 1) * step.unsqueeze(1)).unsqueeze(1)


def load_fde(path: str | Path, num_samples: int) -> Tensor:
    """Per-sample minFDE of another model: a text or ``.npy`` file of ``num_samples`` numbers.

    Sample ``i`` of the file must be window ``i`` of the evaluated split, in the source's order.
    """
    path = Path(path)
    values = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, ndmin=1)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.shape[0] != num_samples:
        raise ValueError(f"{path} holds {values.shape[0]} values, the split has {num_samples}")
    if not np.isfinite(values).all() or (values < 0).any():
        raise ValueError(f"{path} must hold finite non-negative errors")
    return torch.from_numpy(values)
