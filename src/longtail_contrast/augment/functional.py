r"""The four trajectory augmentations of SAIL's AGTA module (§3.4.2), batched over agents.

Every function takes flat agents, ``traj (N, T, 2)`` positions and ``valid (N, T)`` bool
(True = valid), and returns a new ``(traj, valid)`` pair of the same shapes and dtypes:

* `simplify`: Ramer–Douglas–Peucker with the distance to the segment, tolerance $\epsilon_{rdp}$;
* `shift`: one uniform offset $\Delta \sim \mathcal{U}(-\epsilon, \epsilon)^2$ per trajectory;
* `random_mask`: keep each valid point with probability $\rho$;
* `subset`: one contiguous run of $\lceil \gamma n \rceil$ of the $n$ valid points.

Shared rules: no function creates a valid point where there was none; every invalid point of
the output is exactly zero (padding is normalised to zeros even if the input held something
else there); nothing produces NaN; the intensity (``epsilon``, ``magnitude``, ``keep_prob``,
``ratio``) is a Python number or a ``(N,)`` tensor of per-trajectory values; randomness comes
from the optional ``generator`` and each function draws a fixed number of values that does not
depend on the masks, so a fixed seed gives bit-identical results. The inputs are never
modified, and the outputs are differentiable with respect to ``traj`` (the random choices and
the RDP decisions are constants).
"""

from __future__ import annotations

import math
import numbers

import torch
from torch import Tensor

from ..attributes._kinematics import last_valid_step
from ..checks import check_choice, check_positions, check_result, check_valid, compute_dtype
from ._rdp import rdp_keep

__all__ = ["random_mask", "shift", "simplify", "subset"]

FILLS = ("drop", "interpolate")
ANCHORS = ("random", "end")


# ---------------------------------------------------------------------------- public functions


def simplify(
    traj: Tensor, valid: Tensor | None, epsilon: float | Tensor, *, fill: str = "drop"
) -> tuple[Tensor, Tensor]:
    r"""Ramer–Douglas–Peucker simplification of each trajectory (the paper's *Simplify*).

    Over the valid points $c_1, \dots, c_n$ of a trajectory (in time order), RDP keeps the
    end points and recursively, for the current pair of kept points $(c_s, c_e)$, the
    intermediate point farthest from the **segment** $[c_s, c_e]$ if that distance exceeds
    $\epsilon_{rdp}$:

    $$
    k = \arg\max_{s < i < e} \operatorname{dist}(c_i, [c_s, c_e]), \qquad
    \text{keep } c_k \iff \operatorname{dist}(c_k, [c_s, c_e]) > \epsilon_{rdp},
    $$

    then recurses on $(c_s, c_k)$ and $(c_k, c_e)$. The result satisfies the paper's
    $\operatorname{dist}(c_i, [c_s, c_e]) \le \epsilon_{rdp}$ for every dropped $c_i$ and its
    enclosing kept pair. The distance is to the segment, not to the infinite line (as in the
    paper's prose and in GEOS/shapely): with $a = c_s$, $b = c_e$,

    $$
    \operatorname{dist}^2(p, [a, b]) = \frac{\big((b - a) \times (p - a)\big)^2
        + \min(0, u)^2 + \max(0, u - \lVert b - a \rVert^2)^2}{\lVert b - a \rVert^2},
    \qquad u = (p - a) \cdot (b - a),
    $$

    which is the perpendicular distance when the projection falls inside the segment and the
    distance to the nearer end point otherwise ($\lVert p - a \rVert$ for a degenerate
    segment $a = b$).

    Parameters
    ----------
    traj : Tensor
        ``(N, T, 2)`` floating positions; finite everywhere (padding is zeros, never NaN).
    valid : Tensor or None
        ``(N, T)`` bool, True = valid; ``None`` means every point is valid. Invalid points
        take no part: RDP runs over the valid points of each row, in time order.
    epsilon : float or Tensor
        $\epsilon_{rdp} \ge 0$, in the units of ``traj`` (metres); a number or a ``(N,)``
        tensor of per-trajectory tolerances.
    fill : {"drop", "interpolate"}
        ``"drop"`` (default): dropped points become invalid and zero, like masked ones.
        ``"interpolate"``: dropped points stay valid and are moved onto the straight line
        between the kept points before and after them, linearly in time (time = the step
        index, i.e. a uniform ``dt``), so the view keeps the input's sampling.

    Returns
    -------
    traj : Tensor
        ``(N, T, 2)``, same dtype; kept points unchanged, invalid points zero.
    valid : Tensor
        ``(N, T)`` bool: the kept points (``"drop"``) or the input mask (``"interpolate"``).

    Notes
    -----
    The comparison is strict ($> \epsilon$), as in GEOS: with $\epsilon = 0$, interior
    points lying exactly on the segment between their kept neighbours are dropped (an exactly
    straight, evenly sampled trajectory keeps only its end points), and every point that is
    not collinear with its two valid neighbours is kept. The first and last valid points are
    always kept; a row with one or two valid points is unchanged. Ties in the maximal
    distance go to the earliest point, as in the textbook recursion and GEOS.

    The decisions are computed in float32 (float64 stays float64), without gradient, on
    coordinates relative to each row's first valid point (global map coordinates keep their
    precision). The recursion is vectorised: all open segments of all trajectories at one
    recursion depth are processed by one batch of tensor operations, so the Python loop runs
    over depths (at most $T - 2$), never over agents.

    Examples
    --------
    >>> traj = torch.tensor([[[0.0, 0.0], [1.0, 0.1], [2.0, -0.1], [3.0, 5.0], [4.0, 0.0]]])
    >>> valid = torch.ones(1, 5, dtype=torch.bool)
    >>> simplify(traj, valid, 0.5)[1]
    tensor([[ True, False,  True,  True,  True]])
    """
    valid = _check_inputs(traj, valid)
    fill = check_choice("fill", fill, FILLS)
    tolerance = _per_sample("epsilon", epsilon, valid.shape[0], traj.device, low=0.0)
    return _simplify(traj, valid, tolerance, fill)


def shift(
    traj: Tensor,
    valid: Tensor | None,
    magnitude: float | Tensor,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    r"""Translate every trajectory by one random offset (the paper's *Shift*).

    $$
    T'_o = \{c_1 + \Delta, \dots, c_{t_o} + \Delta\}, \qquad
    \Delta = (\delta_x, \delta_y), \quad \delta_x, \delta_y \sim \mathcal{U}(-\epsilon, \epsilon),
    $$

    with one $\Delta$ per trajectory, shared by all its points (the paper's equation: a
    rigid translation, so the shape and the velocities are unchanged).

    Parameters
    ----------
    traj : Tensor
        ``(N, T, 2)`` floating positions, finite.
    valid : Tensor or None
        ``(N, T)`` bool, True = valid (``None``: all valid). Only valid points move.
    magnitude : float or Tensor
        $\epsilon \ge 0$, the bound of each coordinate of $\Delta$ (units of ``traj``); a number
        or a ``(N,)`` tensor. $\lvert \delta_x \rvert, \lvert \delta_y \rvert \le \epsilon$, so
        the displacement is at most $\sqrt{2}\,\epsilon$ long. The paper's cap
        $\epsilon \le \epsilon_{\max}$ is enforced by the caller
        (`AttributeGuidedAugmenter` uses $\epsilon = i\,\epsilon_{\max}$, $i \in [0, 1]$).
    generator : torch.Generator, optional
        Source of the ``(N, 2)`` uniform draws.

    Returns
    -------
    traj : Tensor
        ``(N, T, 2)``: valid points shifted, invalid points zero.
    valid : Tensor
        ``(N, T)``, a copy of the input mask.
    """
    valid = _check_inputs(traj, valid)
    bound = _per_sample("magnitude", magnitude, valid.shape[0], traj.device, low=0.0)
    return _shift(traj, valid, bound, generator)


def random_mask(
    traj: Tensor,
    valid: Tensor | None,
    keep_prob: float | Tensor,
    generator: torch.Generator | None = None,
    *,
    keep_last: bool = True,
) -> tuple[Tensor, Tensor]:
    r"""Drop points at random (the paper's *Mask*).

    $$
    T'_o = \begin{cases} c_i, & b_i = 1 \\ 0, & b_i = 0 \end{cases}, \qquad
    b_i \sim \mathcal{B}(\rho),
    $$

    independently for every valid point; a dropped point becomes zero **and invalid**
    (the mask is how a model tells a dropped point from a point at the origin).

    Parameters
    ----------
    traj : Tensor
        ``(N, T, 2)`` floating positions, finite.
    valid : Tensor or None
        ``(N, T)`` bool, True = valid (``None``: all valid).
    keep_prob : float or Tensor
        $\rho \in (0, 1]$, the retention probability; a number or a ``(N,)`` tensor.
    generator : torch.Generator, optional
        Source of the ``(N, T)`` uniform draws.
    keep_last : bool
        Protect the last valid point (the current position, the origin of an agent-centric
        frame and the point most encoders anchor on): it is always kept, so a masked
        trajectory is never empty. Default True; with False every valid point, the last one
        included, is kept with probability $\rho$.

    Returns
    -------
    traj : Tensor
        ``(N, T, 2)``: kept points unchanged, everything else zero.
    valid : Tensor
        ``(N, T)`` bool, the kept points.
    """
    valid = _check_inputs(traj, valid)
    rho = _per_sample("keep_prob", keep_prob, valid.shape[0], traj.device, low=0.0, low_open=True)
    return _random_mask(traj, valid, rho, generator, keep_last=keep_last)


def subset(
    traj: Tensor,
    valid: Tensor | None,
    ratio: float | Tensor,
    generator: torch.Generator | None = None,
    *,
    anchor: str = "random",
) -> tuple[Tensor, Tensor]:
    r"""Keep one contiguous run of the valid points (the paper's *Subset*).

    $$
    T'_o = \{c_i, \dots, c_{i + k - 1}\}, \qquad k = \lceil \gamma\, n \rceil, \qquad
    i \sim \mathcal{U}\{1, \dots, n - k + 1\},
    $$

    over the $n$ valid points $c_1, \dots, c_n$ of each trajectory (in time order; gaps in
    the mask do not break a run). The rest becomes zero and invalid. The paper writes
    $\{c_i, \dots, c_{i + \gamma n}\}$; we read it as $\lceil \gamma n \rceil$ points so that
    $\gamma = 1$ keeps the whole trajectory and any $\gamma > 0$ keeps at least one point.

    Parameters
    ----------
    traj : Tensor
        ``(N, T, 2)`` floating positions, finite.
    valid : Tensor or None
        ``(N, T)`` bool, True = valid (``None``: all valid).
    ratio : float or Tensor
        $\gamma \in (0, 1]$; a number or a ``(N,)`` tensor. $\gamma n$ is computed in
        float64.
    generator : torch.Generator, optional
        Source of the ``(N,)`` uniform draws of the start.
    anchor : {"random", "end"}
        ``"random"`` (the paper): a uniform start $i$. ``"end"``: the run ends at the last
        valid point (an agent observed only for its most recent $\lceil \gamma n \rceil$
        steps); no random draw is made.

    Returns
    -------
    traj : Tensor
        ``(N, T, 2)``: the run unchanged, everything else zero.
    valid : Tensor
        ``(N, T)`` bool, the run.
    """
    valid = _check_inputs(traj, valid)
    anchor = check_choice("anchor", anchor, ANCHORS)
    gamma = _per_sample("ratio", ratio, valid.shape[0], traj.device, low=0.0, low_open=True)
    return _subset(traj, valid, gamma, generator, anchor=anchor)


# ---------------------------------------------------------------------------- implementations
# The private versions take validated inputs and ``(N,)`` float64 parameters already in range;
# `AttributeGuidedAugmenter` calls them directly so the batch is validated once.


def _simplify(traj: Tensor, valid: Tensor, epsilon: Tensor, fill: str) -> tuple[Tensor, Tensor]:
    with torch.no_grad():
        points = traj.detach().to(compute_dtype(traj))
        keep = rdp_keep(points, valid, epsilon.to(points.dtype))
    if fill == "drop":
        return _zero_invalid(traj, keep), keep
    return _interpolate_dropped(traj, valid, keep), valid.clone()


def _shift(
    traj: Tensor, valid: Tensor, magnitude: Tensor, generator: torch.Generator | None
) -> tuple[Tensor, Tensor]:
    n = valid.shape[0]
    dtype = compute_dtype(traj)
    unit = torch.rand(n, 2, generator=generator, device=traj.device, dtype=dtype) * 2 - 1
    offset = (unit * magnitude.to(dtype).unsqueeze(1)).to(traj.dtype)  # (N, 2), |.| <= bound
    shifted = check_result("shift", _zero_invalid(traj + offset.unsqueeze(1), valid))
    return shifted, valid.clone()


def _random_mask(
    traj: Tensor,
    valid: Tensor,
    keep_prob: Tensor,
    generator: torch.Generator | None,
    *,
    keep_last: bool = True,
) -> tuple[Tensor, Tensor]:
    draws = torch.rand(valid.shape, generator=generator, device=traj.device)
    keep = valid & (draws < keep_prob.to(draws.dtype).unsqueeze(1))
    if keep_last:
        keep = keep | _last_valid(valid)
    return _zero_invalid(traj, keep), keep


def _subset(
    traj: Tensor,
    valid: Tensor,
    ratio: Tensor,
    generator: torch.Generator | None,
    *,
    anchor: str = "random",
) -> tuple[Tensor, Tensor]:
    n = valid.shape[0]
    count = valid.sum(dim=1)
    length = torch.ceil(ratio * count).long().clamp_(max=count)  # (N,), >= 1 when count >= 1
    room = count - length  # number of possible starts - 1
    if anchor == "random":
        draws = torch.rand(n, generator=generator, device=traj.device, dtype=torch.float64)
        start = torch.minimum(torch.floor(draws * (room + 1)).long(), room)
    else:
        start = room
    rank = valid.cumsum(dim=1) - 1  # rank of each valid point among the valid ones
    keep = valid & (rank >= start.unsqueeze(1)) & (rank < (start + length).unsqueeze(1))
    return _zero_invalid(traj, keep), keep


def _interpolate_dropped(traj: Tensor, valid: Tensor, keep: Tensor) -> Tensor:
    """Move every valid, dropped point onto the line between its kept neighbours, in time."""
    n, steps = valid.shape
    time = torch.arange(steps, device=traj.device)
    before = torch.where(keep, time, -1).cummax(dim=1).values
    after = torch.where(keep, time, steps).flip(1).cummin(dim=1).values.flip(1)
    before = before.clamp(0, steps - 1)
    after = after.clamp(0, steps - 1)
    span = (after - before).clamp(min=1).to(traj.dtype)
    weight = (time - before).to(traj.dtype) / span  # 0 at kept points
    a = traj.gather(1, before.unsqueeze(2).expand(n, steps, 2))
    b = traj.gather(1, after.unsqueeze(2).expand(n, steps, 2))
    filled = a + weight.unsqueeze(2) * (b - a)
    return _zero_invalid(filled, valid)


# ---------------------------------------------------------------------------- helpers


def _zero_invalid(traj: Tensor, valid: Tensor) -> Tensor:
    """``traj`` with every invalid point set to +0.0 (a product: much faster than ``where``)."""
    return (traj * valid.unsqueeze(2).to(traj.dtype)).add_(0.0)  # + 0.0 turns -0.0 into +0.0


def _last_valid(valid: Tensor) -> Tensor:
    """``(N, T)`` bool, True at the last valid step of each row (none for an empty row)."""
    if valid.shape[1] == 0:
        return valid.clone()
    time = torch.arange(valid.shape[1], device=valid.device)
    return time == last_valid_step(valid).unsqueeze(1)


def _check_inputs(traj: Tensor, valid: Tensor | None) -> Tensor:
    """Validate ``traj (N, T, 2)`` and ``valid (N, T)``; return the mask (all True for None)."""
    check_positions("traj", traj, "(N, T, 2)", 3)
    return check_valid("valid", valid, tuple(traj.shape[:2]), traj.device)


def _per_sample(
    name: str,
    value: float | Tensor,
    n: int,
    device: torch.device,
    *,
    low: float,
    low_open: bool = False,
    high: float | None = None,
) -> Tensor:
    """``value`` (a number, a 0-d or a ``(n,)`` tensor) as a ``(n,)`` float64 tensor in range.

    The range is ``(low, high]`` when ``low_open`` else ``[low, high]``; values must be
    finite. ``high`` defaults to 1 for an open ``low`` (a probability or a ratio) and to
    infinity otherwise. Raises naming ``name``.
    """
    if high is None:
        high = 1.0 if low_open else math.inf
    if isinstance(value, Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be a real number or a ({n},) tensor, got {value.dtype}")
        if value.dim() > 1 or (value.dim() == 1 and value.shape[0] != n):
            raise ValueError(
                f"{name} must be a number or a ({n},) tensor, got {tuple(value.shape)}"
            )
        values = value.detach().to(device=device, dtype=torch.float64).expand(n)
    elif isinstance(value, numbers.Real) and not isinstance(value, bool):
        values = torch.full((n,), float(value), dtype=torch.float64, device=device)
    else:
        raise TypeError(
            f"{name} must be a real number or a ({n},) tensor, got {type(value).__name__}"
        )
    interval = f"{'(' if low_open else '['}{low:g}, {high:g}{']' if math.isfinite(high) else ')'}"
    if values.numel() > 0:
        bad = ~torch.isfinite(values) | (values > high)
        bad |= (values <= low) if low_open else (values < low)
        if bool(bad.any()):
            offending = values[bad][0].item()
            raise ValueError(f"{name} must be finite and lie in {interval}, got {offending}")
    elif not isinstance(value, Tensor):
        number = float(value)
        too_low = number <= low if low_open else number < low
        if not math.isfinite(number) or too_low or number > high:
            raise ValueError(f"{name} must be finite and lie in {interval}, got {number}")
    return values
