r"""The SAIL task loss $L_{task} = L_{target} + L_{reg} + L_{cls}$ (SAIL §3.10).

The best mode $k^*$ of each sample is the one with the lowest average displacement error over
its valid future steps, chosen without gradient. Then, per sample,

$$
L_{target} = \mathrm{ADE}_{k^*}, \qquad
L_{reg} = \frac{1}{|V|} \sum_{t \in V} \sum_{j \in \{x, y\}}
    \log(2 s_{t,j}^{k^*}) + \frac{|x_{t,j} - c_{t,j}^{k^*}|}{s_{t,j}^{k^*}}, \qquad
L_{cls} = -\log \mathrm{softmax}(\text{logits})_{k^*},
$$

each averaged over the samples with at least one valid future step $V \neq \emptyset$.
Everything is computed in float32 (float64 if the inputs are), also under autocast.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from .predictor import SAILOutput

__all__ = ["best_mode", "task_loss"]


def task_loss(
    output: SAILOutput, future: Tensor, future_valid: Tensor | None = None
) -> dict[str, Tensor]:
    """``{"target", "reg", "cls", "total"}`` scalars for one batch.

    Parameters
    ----------
    output : SAILOutput
        The predictor's output: ``loc``/``scale`` ``(N, K, T, 2)``, ``logits`` ``(N, K)``.
    future : Tensor
        ``(N, T, 2)`` ground-truth future positions (finite; zeros where invalid).
    future_valid : Tensor, optional
        ``(N, T)`` bool, True = valid step; ``None`` means all valid. Invalid steps are
        ignored by every term; a sample without valid steps is left out. With nothing valid
        every term is a zero connected to the graph.
    """
    loc, scale, logits = output.loc, output.scale, output.logits
    if loc.dim() != 4 or loc.shape[-1] != 2 or scale.shape != loc.shape:
        raise ValueError(
            f"output.loc and output.scale must both be (N, K, T, 2), got {tuple(loc.shape)} "
            f"and {tuple(scale.shape)}"
        )
    n, k, t, _ = loc.shape
    if logits.shape != (n, k):
        raise ValueError(f"output.logits must be (N, K) = ({n}, {k}), got {tuple(logits.shape)}")
    if future.shape != (n, t, 2):
        raise ValueError(f"future must be (N, T, 2) = ({n}, {t}, 2), got {tuple(future.shape)}")
    if not torch.isfinite(future).all():
        raise ValueError("future must be finite (pad invalid steps with zeros, never NaN)")
    if future_valid is None:
        future_valid = torch.ones(n, t, dtype=torch.bool, device=future.device)
    elif future_valid.dtype != torch.bool or future_valid.shape != (n, t):
        raise ValueError(
            f"future_valid must be a bool (N, T) = ({n}, {t}) tensor, got "
            f"{future_valid.dtype} {tuple(future_valid.shape)}"
        )

    with torch.autocast(device_type=loc.device.type, enabled=False):
        dtype = torch.float64 if torch.float64 in (loc.dtype, future.dtype) else torch.float32
        loc, scale, logits = loc.to(dtype), scale.to(dtype), logits.to(dtype)
        future = future.to(dtype)
        weight = future_valid.to(dtype)  # (N, T)
        steps = weight.sum(dim=1)  # (N,)
        has_valid = steps > 0
        per_step = weight / steps.clamp(min=1).unsqueeze(1)  # mean over the valid steps

        error = future.unsqueeze(1) - loc  # (N, K, T, 2)
        ade = _mode_ade(error, future_valid, per_step)  # (N, K)
        best = ade.detach().argmin(dim=1)  # (N,)
        rows = torch.arange(n, device=loc.device)

        target = ade[rows, best]
        best_scale = scale[rows, best]  # (N, T, 2)
        nll = (torch.log(2 * best_scale) + error[rows, best].abs() / best_scale).sum(-1)
        nll = torch.where(future_valid, nll, 0.0)
        reg = (nll * per_step).sum(-1)
        cls = F.cross_entropy(logits, best, reduction="none")

        count = has_valid.sum()
        anchor = loc.sum() * 0 + scale.sum() * 0 + logits.sum() * 0

        def mean(values: Tensor) -> Tensor:
            if int(count) == 0:
                return anchor
            return torch.where(has_valid, values, 0.0).sum() / count

        terms = {"target": mean(target), "reg": mean(reg), "cls": mean(cls)}
    terms["total"] = terms["target"] + terms["reg"] + terms["cls"]
    return terms


@torch.no_grad()
def best_mode(loc: Tensor, future: Tensor, future_valid: Tensor) -> Tensor:
    """``(N,)`` $k^*$, the mode of lowest ADE over the valid steps, as in `task_loss`.

    ``loc (N, K, T, 2)``, ``future (N, T, 2)``, ``future_valid (N, T)`` bool. A sample without
    a valid step gets mode 0 (`task_loss` leaves such samples out).
    """
    dtype = torch.float64 if torch.float64 in (loc.dtype, future.dtype) else torch.float32
    weight = future_valid.to(dtype)
    per_step = weight / weight.sum(dim=1).clamp(min=1).unsqueeze(1)
    error = future.to(dtype).unsqueeze(1) - loc.to(dtype)
    return _mode_ade(error, future_valid, per_step).argmin(dim=1)


def _mode_ade(error: Tensor, future_valid: Tensor, per_step: Tensor) -> Tensor:
    """``(N, K)`` ADE of each mode from its ``(N, K, T, 2)`` errors and the step weights."""
    # sqrt has an infinite gradient at 0: use a safe norm
    distance = torch.where(
        future_valid.unsqueeze(1),
        error.square().sum(-1).clamp(min=1e-12).sqrt(),
        0.0,
    )  # (N, K, T)
    return (distance * per_step.unsqueeze(1)).sum(-1)
