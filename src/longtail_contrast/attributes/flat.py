"""The three long-tail attributes of flat, PyG-style agents (HiVT, QCNet), and the baseline
that $y_e$ reads by default."""

from __future__ import annotations

import torch
from torch import Tensor

from ..checks import (
    check_count,
    check_dt,
    check_features,
    check_labels,
    check_positions,
    check_valid,
)
from .measures import collision_risk, prediction_error, state_complexity

__all__ = ["constant_velocity", "flat_attributes"]


def constant_velocity(
    history: Tensor, future_steps: int, history_valid: Tensor | None = None
) -> Tensor:
    """Extrapolate the last observed step: ``(N, T_obs, 2)`` -> ``(N, 1, future_steps, 2)``.

    The velocity is the last observed displacement per step (zero when the last two
    observed points are not both valid), so the prediction is one mode that keeps it.
    """
    check_positions("history", history, "(N, T_obs, 2)", 3)
    if history.shape[1] < 1:
        raise ValueError(f"history must be (N, T_obs >= 1, 2), got {tuple(history.shape)}")
    future_steps = check_count("future_steps", future_steps)
    if history_valid is not None:
        check_valid("history_valid", history_valid, tuple(history.shape[:2]), history.device)
    if history.shape[1] == 1:
        step = torch.zeros_like(history[:, 0])
    else:
        step = history[:, -1] - history[:, -2]
        if history_valid is not None:
            step = step * (history_valid[:, -1] & history_valid[:, -2]).unsqueeze(-1)
    ahead = torch.arange(1, future_steps + 1, dtype=history.dtype, device=history.device)
    return (history[:, -1:] + ahead.view(1, -1, 1) * step.unsqueeze(1)).unsqueeze(1)


def flat_attributes(
    positions: Tensor,
    valid: Tensor,
    batch: Tensor,
    *,
    history_steps: int,
    dt: float,
    baseline_fde: Tensor | None = None,
) -> Tensor:
    r"""$(y_e, y_r, y_s)$ of every agent of a flat batch, vectorised over its scenes.

    * $y_e$: the final displacement error of constant velocity from the history
      (`constant_velocity`), or ``baseline_fde`` (another model's per-agent FDE);
    * $y_r$: `collision_risk` of each agent against the **other agents of its scene** (by
      ``batch``) over the whole window;
    * $y_s$: `state_complexity` over history and future.

    Parameters
    ----------
    positions : Tensor
        ``(N, T, 2)`` positions over the whole window (history then future), metres, in a
        frame shared by the agents of a scene (HiVT's ``positions``; QCNet's
        ``position[..., :2]``).
    valid : Tensor
        ``(N, T)`` bool (HiVT: ``~padding_mask``; QCNet: ``valid_mask``).
    batch : Tensor
        ``(N,)`` int64 scene of each agent (PyG's ``batch``).
    history_steps : int
        $T_h$, the observed steps; the remaining ``T - T_h`` are the future.
    dt : float
        Seconds between steps (Argoverse 0.1).
    baseline_fde : Tensor, optional
        ``(N,)`` per-agent FDE of another model, for $y_e$.

    Returns
    -------
    Tensor
        ``(N, 3)`` raw attributes, for `AttributeNormalizer` and then the objective's
        ``attributes=``; an agent without the steps an attribute needs gets 0 for it.
    """
    check_positions("positions", positions, "(N, T, 2)", 3)
    n, steps, _ = positions.shape
    valid = check_valid("valid", valid, (n, steps), positions.device)
    check_labels("batch", batch, n)
    if n and int(batch.min()) < 0:
        raise ValueError("batch must hold scene indices >= 0")
    history_steps = check_count("history_steps", history_steps)
    if not history_steps < steps:
        raise ValueError(f"history_steps must lie in [1, {steps}), got {history_steps}")
    dt = check_dt(dt)
    history, future = positions[:, :history_steps], positions[:, history_steps:]
    if baseline_fde is None:
        baseline = constant_velocity(history, steps - history_steps, valid[:, :history_steps])
        error = prediction_error(baseline, future, valid[:, history_steps:])
    else:
        check_features("baseline_fde", baseline_fde, f"({n},)", 1)
        if baseline_fde.shape != (n,):
            raise ValueError(f"baseline_fde must be ({n},), got {tuple(baseline_fde.shape)}")
        error = baseline_fde
    others, others_valid = _scene_mates(positions, valid, batch)
    risk = collision_risk(positions, others, dt, valid, others_valid=others_valid)
    complexity = state_complexity(positions, dt, valid)
    return torch.stack([error.to(risk.dtype), risk, complexity.to(risk.dtype)], dim=1)


def _scene_mates(positions: Tensor, valid: Tensor, batch: Tensor) -> tuple[Tensor, Tensor]:
    """``(N, M, T, 2)`` tracks of the agents of each agent's scene (``M`` the largest scene)
    with ``(N, M, T)`` validity, the agent itself marked invalid."""
    n, steps, _ = positions.shape
    if n == 0:
        return positions.new_zeros(0, 0, steps, 2), valid.new_zeros(0, 0, steps)
    order = torch.argsort(batch, stable=True)
    counts = torch.bincount(batch)
    first = torch.cumsum(counts, 0) - counts
    slot = torch.empty_like(batch)
    slot[order] = torch.arange(n, device=batch.device) - first[batch[order]]
    scenes, size = counts.shape[0], int(counts.max())
    dense = positions.new_zeros(scenes, size, steps, 2)
    dense_valid = valid.new_zeros(scenes, size, steps)
    dense[batch, slot], dense_valid[batch, slot] = positions, valid
    mates, mates_valid = dense[batch], dense_valid[batch].clone()  # (N, M, T, ...)
    mates_valid[torch.arange(n, device=batch.device), slot] = False  # not its own neighbour
    return mates, mates_valid
