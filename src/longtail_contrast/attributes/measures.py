r"""The three long-tail attributes of SAIL §3.3: prediction error, collision risk, state complexity.

All functions are vectorised over agents, neighbours and time, take validity
masks (True = valid), and never return NaN: a quantity with nothing to
compute it from is 0, and `state_components` says where that happened.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from ..checks import (
    check_count,
    check_dt,
    check_non_negative,
    check_positions,
    check_positive,
    check_real,
    check_result,
    check_valid,
    compute_dtype,
)
from ._kinematics import last_valid_step, motion

__all__ = [
    "StateComponents",
    "collision_risk",
    "finite_difference_velocity",
    "prediction_error",
    "state_complexity",
    "state_components",
]

# Targets per chunk in collision_risk: keeps the (chunk, A, T) planes cache-sized.
_TARGET_CHUNK = 512


def prediction_error(pred: Tensor, gt: Tensor, valid: Tensor | None = None) -> Tensor:
    r"""Eq. (1): the final displacement error of the best mode.

    $$
    y_e = \min_{k} \big\| \hat{c}^{\,k}_{t^*} - c_{t^*} \big\|_2 ,
    $$

    with $t^*$ the last valid future step of each sample.

    Parameters
    ----------
    pred : Tensor
        ``(N, K, T, 2)`` predicted positions of ``K`` modes.
    gt : Tensor
        ``(N, T, 2)`` ground-truth future positions.
    valid : Tensor, optional
        ``(N, T)`` bool, True where the ground truth exists.

    Returns
    -------
    Tensor
        ``(N,)`` metres; 0 for a sample without any valid step.
    """
    check_positions("pred", pred, "(N, K, T, 2)", 4)
    check_positions("gt", gt, "(N, T, 2)", 3)
    n, _, steps, _ = pred.shape
    if gt.shape != (n, steps, 2):
        raise ValueError(f"gt must be ({n}, {steps}, 2) to match pred, got {tuple(gt.shape)}")
    if pred.shape[1] == 0:
        raise ValueError("pred must hold at least one mode (K >= 1), got K = 0")
    valid = check_valid("valid", valid, (n, steps), gt.device)
    dtype = compute_dtype(pred)
    if steps == 0 or n == 0:
        return gt.new_zeros(n, dtype=dtype)
    last = last_valid_step(valid).clamp(min=0)
    rows = torch.arange(n, device=gt.device)
    final_truth = gt[rows, last].to(dtype)  # (N, 2)
    final_pred = pred[rows, :, last].to(dtype)  # (N, K, 2)
    error = torch.linalg.vector_norm(final_pred - final_truth.unsqueeze(1), dim=-1).amin(dim=1)
    return check_result("prediction_error", torch.where(valid.any(dim=1), error, 0.0))


def finite_difference_velocity(
    positions: Tensor, valid: Tensor, dt: float
) -> tuple[Tensor, Tensor]:
    """Velocities by backward differences ``(c_t - c_{t-1}) / dt`` (forward at ``t = 0``).

    Parameters
    ----------
    positions : Tensor
        ``(..., T, 2)``.
    valid : Tensor
        ``(..., T)`` bool.
    dt : float
        Seconds between steps.

    Returns
    -------
    velocity : Tensor
        ``(..., T, 2)``; zeros where undefined (``T = 1``, or an invalid neighbour step).
    velocity_valid : Tensor
        ``(..., T)`` bool, True where both points of the difference are valid.
    """
    if positions.shape[-2] < 2:
        return torch.zeros_like(positions), torch.zeros_like(valid)
    step = (positions[..., 1:, :] - positions[..., :-1, :]) / dt
    step_valid = valid[..., 1:] & valid[..., :-1]
    velocity = torch.cat([step[..., :1, :], step], dim=-2)
    velocity_valid = torch.cat([step_valid[..., :1], step_valid], dim=-1)
    return velocity * velocity_valid.unsqueeze(-1), velocity_valid


def collision_risk(
    target_pos: Tensor,
    others_pos: Tensor,
    dt: float,
    target_valid: Tensor | None = None,
    others_valid: Tensor | None = None,
    *,
    target_vel: Tensor | None = None,
    others_vel: Tensor | None = None,
    contact_distance: float = 0.5,
) -> Tensor:
    r"""Eq. (2): the largest inverse time-to-collision over neighbours and time.

    $$
    y_r = \max_{t,\,j}\;
          \frac{\big[-\Delta c_{j,t} \cdot \Delta v_{j,t}\big]_+}
               {\max\big(\|\Delta c_{j,t}\|, d_{\min}\big)^2},
    \qquad \Delta c = c_j - c_{\text{target}},\;\; \Delta v = v_j - v_{\text{target}} ,
    $$

    the closing speed divided by the distance: $1/\text{TTC}$ in s$^{-1}$.

    Parameters
    ----------
    target_pos : Tensor
        ``(N, T, 2)`` target positions (metres).
    others_pos : Tensor
        ``(N, A, T, 2)`` positions of ``A`` neighbours per target, on the same time steps.
    dt : float
        Seconds between steps (nuScenes 0.5, ETH/UCY 0.4).
    target_valid, others_valid : Tensor, optional
        ``(N, T)`` and ``(N, A, T)`` bool masks.
    target_vel, others_vel : Tensor, optional
        Velocities of the same shapes as the positions; finite differences
        (`finite_difference_velocity`) when omitted.
    contact_distance : float
        $d_{\min}$, metres: distances are floored here so that contact gives a
        finite value (0.5 m, about half a pedestrian's or a bumper-to-bumper gap).

    Returns
    -------
    Tensor
        ``(N,)`` in s$^{-1}$; 0 without neighbours or when none is closing.
    """
    check_positions("target_pos", target_pos, "(N, T, 2)", 3)
    check_positions("others_pos", others_pos, "(N, A, T, 2)", 4)
    n, steps, _ = target_pos.shape
    if others_pos.shape[0] != n or others_pos.shape[2] != steps:
        raise ValueError(
            f"others_pos must be ({n}, A, {steps}, 2) to match target_pos, "
            f"got {tuple(others_pos.shape)}"
        )
    dt = check_dt(dt)
    contact_distance = check_positive("contact_distance", contact_distance)
    num_others = others_pos.shape[1]
    device = target_pos.device
    target_valid = check_valid("target_valid", target_valid, (n, steps), device)
    others_valid = check_valid("others_valid", others_valid, (n, num_others, steps), device)
    dtype = compute_dtype(target_pos)
    target_pos, others_pos = target_pos.to(dtype), others_pos.to(dtype)
    for name, velocity, like in (
        ("target_vel", target_vel, target_pos),
        ("others_vel", others_vel, others_pos),
    ):
        if velocity is not None:
            check_positions(name, velocity, str(tuple(like.shape)), like.dim())
            if velocity.shape != like.shape:
                raise ValueError(f"{name} must be {tuple(like.shape)}, got {tuple(velocity.shape)}")

    risk = torch.zeros(n, dtype=dtype, device=device)
    if num_others == 0 or steps == 0 or n == 0:
        return risk
    explicit_velocities = target_vel is not None or others_vel is not None
    if explicit_velocities and target_vel is None:
        target_vel, moving = finite_difference_velocity(target_pos, target_valid, dt)
        target_valid = target_valid & moving
    if explicit_velocities and others_vel is None:
        others_vel, moving = finite_difference_velocity(others_pos, others_valid, dt)
        others_valid = others_valid & moving
    floor = contact_distance**2
    for start in range(0, n, _TARGET_CHUNK):
        rows = slice(start, start + _TARGET_CHUNK)
        both_valid = target_valid[rows].unsqueeze(1) & others_valid[rows]  # (n, A, T)
        # x and y planes of Δc: contiguous (n, A, T) tensors keep every pass vectorised
        dx = others_pos[rows, ..., 0] - target_pos[rows, None, :, 0]
        dy = others_pos[rows, ..., 1] - target_pos[rows, None, :, 1]
        if not explicit_velocities:
            # finite-difference velocities: Δv is the difference of Δc over one step, valid
            # where both steps are (the forward difference at t = 0, as for the velocities)
            dvx, dvy = _step_difference(dx), _step_difference(dy)
            usable = _step_difference_valid(both_valid)
            scale = 1.0 / dt
        else:
            assert target_vel is not None and others_vel is not None
            dvx = others_vel[rows, ..., 0].to(dtype) - target_vel[rows, None, :, 0].to(dtype)
            dvy = others_vel[rows, ..., 1].to(dtype) - target_vel[rows, None, :, 1].to(dtype)
            usable, scale = both_valid, 1.0
        inverse_ttc = dx * dvx  # Δc·Δv, accumulated in place
        inverse_ttc.addcmul_(dy, dvy)
        squared_distance = dx * dx
        squared_distance.addcmul_(dy, dy).clamp_(min=floor)
        inverse_ttc.neg_().clamp_(min=0).div_(squared_distance)  # [-Δc·Δv]+ / max(|Δc|, d)^2
        inverse_ttc.masked_fill_(~usable, 0.0)
        risk[rows] = inverse_ttc.flatten(1).amax(dim=1) * scale
    return check_result("collision_risk", risk)


def _step_difference(x: Tensor) -> Tensor:
    """``x_t - x_{t-1}`` along the last axis, the forward difference at ``t = 0``."""
    out = torch.empty_like(x)
    if x.shape[-1] < 2:
        return out.zero_()
    torch.sub(x[..., 1:], x[..., :-1], out=out[..., 1:])
    out[..., 0] = out[..., 1]
    return out


def _step_difference_valid(valid: Tensor) -> Tensor:
    """Where `_step_difference` is defined: both of its points valid."""
    out = torch.zeros_like(valid)
    if valid.shape[-1] >= 2:
        out[..., 1:] = valid[..., 1:] & valid[..., :-1]
        out[..., 0] = out[..., 1]
    return out


class StateComponents(NamedTuple):
    """The two terms of the state complexity, before weighting (all ``(N,)``)."""

    max_jerk: Tensor
    """Largest jerk magnitude, m/s³ (0 where undefined)."""
    max_yaw_rate: Tensor
    """Largest absolute yaw rate, rad/s (0 where undefined)."""
    jerk_valid: Tensor
    """True when at least one jerk was computable (4 consecutive valid points)."""
    yaw_rate_valid: Tensor
    """True when at least one yaw rate was computable (two consecutive moving steps)."""


def state_components(
    pos: Tensor,
    dt: float,
    valid: Tensor | None = None,
    smoothing: int | None = None,
    min_speed: float = 0.5,
) -> StateComponents:
    r"""Largest jerk and yaw rate of each trajectory.

    $$
    j_t = \frac{c_{t+3} - 3c_{t+2} + 3c_{t+1} - c_t}{\Delta t^3}, \qquad
    \omega_t = \frac{\operatorname{wrap}(\theta_{t+1} - \theta_t)}{\Delta t},\;\;
    \theta_t = \operatorname{atan2}(v_{y,t}, v_{x,t}),\;\; v_t = \frac{c_{t+1} - c_t}{\Delta t}
    $$

    ``wrap`` maps a heading difference to $(-\pi, \pi]$, which is the same as
    unwrapping the heading first: a heading crossing $\pm\pi$ gives no spike.

    Parameters
    ----------
    pos : Tensor
        ``(N, T, 2)`` positions, metres.
    dt : float
        Seconds between steps.
    valid : Tensor, optional
        ``(N, T)`` bool.
    smoothing : int, optional
        Odd Savitzky–Golay window (polynomial order 3) applied to the positions
        before differencing; a smoothed point is valid only if its whole window
        is. Raw third differences at 10 Hz are dominated by noise; at the 2–2.5 Hz
        of nuScenes and ETH/UCY raw differences are usable. Default: none.
    min_speed : float
        m/s; a heading is only defined for a moving agent, so yaw rates involving a
        slower step are ignored (0.5 m/s: a slow walk; below it, position noise
        makes the heading arbitrary).

    Returns
    -------
    StateComponents
    """
    check_positions("pos", pos, "(N, T, 2)", 3)
    dt = check_dt(dt)
    n, steps, _ = pos.shape
    valid = check_valid("valid", valid, (n, steps), pos.device)
    check_non_negative("min_speed", min_speed, " m/s")
    pos = pos.to(compute_dtype(pos))
    if smoothing is not None:
        pos, valid = _savitzky_golay(pos, valid, smoothing)

    zeros = pos.new_zeros(n)
    if steps >= 4:
        jerk = (pos[:, 3:] - 3 * pos[:, 2:-1] + 3 * pos[:, 1:-2] - pos[:, :-3]) / dt**3
        jerk_ok = valid[:, 3:] & valid[:, 2:-1] & valid[:, 1:-2] & valid[:, :-3]
        jerk_norm = torch.where(jerk_ok, torch.linalg.vector_norm(jerk, dim=-1), 0.0)
        max_jerk, jerk_valid = jerk_norm.amax(dim=1), jerk_ok.any(dim=1)
    else:
        max_jerk, jerk_valid = zeros, torch.zeros(n, dtype=torch.bool, device=pos.device)
    if steps >= 3:
        kinematics = motion(pos, valid, dt, min_speed)
        yaw_rate = kinematics.turn / dt
        yaw_ok = kinematics.turn_valid
        max_yaw_rate = torch.where(yaw_ok, yaw_rate.abs(), 0.0).amax(dim=1)
        yaw_rate_valid = yaw_ok.any(dim=1)
    else:
        max_yaw_rate, yaw_rate_valid = zeros, torch.zeros(n, dtype=torch.bool, device=pos.device)
    check_result("state_components", max_jerk)
    check_result("state_components", max_yaw_rate)
    return StateComponents(max_jerk, max_yaw_rate, jerk_valid, yaw_rate_valid)


def state_complexity(
    pos: Tensor,
    dt: float,
    valid: Tensor | None = None,
    alpha: float = 1.0,
    beta: float = 1.0,
    smoothing: int | None = None,
    min_speed: float = 0.5,
) -> Tensor:
    r"""Eq. (3): $y_s = \alpha \max_t \|j_t\| + \beta \max_t |\omega_t|$.

    Parameters
    ----------
    pos : Tensor
        ``(N, T, 2)`` positions, metres.
    dt : float
        Seconds between steps.
    valid : Tensor, optional
        ``(N, T)`` bool.
    alpha : float
        Weight of the jerk term (s³/m · unit of $y_s$); 1 as the paper gives no value.
    beta : float
        Weight of the yaw-rate term (s/rad · unit of $y_s$); 1 as the paper gives no value.
    smoothing, min_speed
        As in `state_components`.

    Returns
    -------
    Tensor
        ``(N,)``; a term that cannot be computed contributes 0.
    """
    for name, weight in (("alpha", alpha), ("beta", beta)):
        if not math.isfinite(check_real(name, weight)):
            raise ValueError(f"{name} must be a finite number, got {weight}")
    components = state_components(pos, dt, valid, smoothing=smoothing, min_speed=min_speed)
    return check_result(
        "state_complexity", alpha * components.max_jerk + beta * components.max_yaw_rate
    )


def _savitzky_golay(pos: Tensor, valid: Tensor, window: int) -> tuple[Tensor, Tensor]:
    """Cubic Savitzky–Golay smoothing along time; points whose window is not fully valid drop.

    The convolutions run outside autocast, in ``pos``'s dtype (float32 or float64): under
    bfloat16 autocast they would smooth 60 % off.
    """
    from scipy.signal import savgol_coeffs

    if check_count("smoothing", window, 5) % 2 == 0:
        raise ValueError(f"smoothing must be an odd window length >= 5, got {window}")
    n, steps, _ = pos.shape
    if steps < window or n == 0:
        return pos, torch.zeros_like(valid)
    weights = torch.as_tensor(savgol_coeffs(window, 3), dtype=pos.dtype, device=pos.device)
    signal = (pos * valid.unsqueeze(-1)).permute(0, 2, 1).reshape(n * 2, 1, steps)
    with torch.autocast(device_type=pos.device.type, enabled=False):
        smoothed = torch.nn.functional.conv1d(signal, weights.flip(0).view(1, 1, -1))
        window_valid = (
            torch.nn.functional.conv1d(
                valid.to(pos.dtype).unsqueeze(1),
                torch.ones(1, 1, window, dtype=pos.dtype, device=pos.device),
            ).squeeze(1)
            > window - 0.5
        )
    half = window // 2
    out = torch.zeros_like(pos)
    out[:, half : steps - half] = smoothed.view(n, 2, -1).permute(0, 2, 1)
    out_valid = torch.zeros_like(valid)
    out_valid[:, half : steps - half] = window_valid
    return out * out_valid.unsqueeze(-1), out_valid
