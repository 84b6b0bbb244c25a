r"""Cosine momentum schedule and the momentum (key) encoder of AMCL.

The paper (SAIL §3.6) replaces MoCo's fixed momentum with

$$
m(e) = m_f - (m_f - m_b)\,\frac{1 + \cos(\pi e / E_{\max})}{2},
\qquad
\theta_k \leftarrow m(e)\,\theta_k + (1 - m(e))\,\theta_q .
$$
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from torch import Tensor, nn

from .checks import check_positive, check_real

__all__ = ["CosineMomentumSchedule", "MomentumEncoder"]


class CosineMomentumSchedule:
    r"""Cosine schedule of the momentum coefficient, from ``base`` to ``final``.

    $$
    m(e) = m_f - (m_f - m_b)\,\frac{1 + \cos(\pi e / E)}{2}, \qquad e \in [0, E]
    $$

    Parameters
    ----------
    base : float
        $m_b$, the momentum at the start of training (paper: 0.95).
    final : float
        $m_f$, the momentum at the end of training (paper: 0.999).
    total : float
        $E_{\max}$, the training length in the unit ``progress`` is given in
        (epochs by default; paper: 120).

    Examples
    --------
    >>> schedule = CosineMomentumSchedule(base=0.95, final=0.999, total=120)
    >>> schedule(0.0), schedule(120.0)
    (0.95, 0.999)
    """

    def __init__(self, *, base: float = 0.95, final: float = 0.999, total: float = 120) -> None:
        for name, value in (("base", base), ("final", final)):
            if not 0.0 <= check_real(name, value) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {value}")
        self.base = float(base)
        self.final = float(final)
        self.total = check_positive("total", total)

    def __call__(self, progress: float) -> float:
        """Momentum at ``progress`` (fractional epochs allowed), clamped to ``[0, total]``."""
        progress = check_real("progress", progress)
        if math.isnan(progress):
            raise ValueError("progress must be a number, got nan")
        e = min(max(progress, 0.0), self.total)
        return (
            self.final - (self.final - self.base) * (1.0 + math.cos(math.pi * e / self.total)) / 2.0
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base={self.base}, final={self.final}, total={self.total})"


class MomentumEncoder(nn.Module):
    r"""An exponential-moving-average copy of an encoder (MoCo's key encoder).

    Holds a deep copy of ``module`` whose parameters never require grad. Each
    `update` moves the copy towards the online module,
    $\theta_k \leftarrow m\,\theta_k + (1 - m)\,\theta_q$, with
    $m$ from ``schedule``, and copies the buffers (e.g. BatchNorm
    statistics).

    The online module is referenced, not registered: ``state_dict()`` holds
    only the copy (``target.*``), and moving the online module to another
    device is the caller's business (move the parent model that owns both).

    Parameters
    ----------
    module : nn.Module
        The online (query) encoder $\theta_q$. Pass the bare module, not a
        ``DistributedDataParallel`` wrapper.
    schedule : CosineMomentumSchedule
        Gives the momentum for a training progress (any callable from a progress to a
        momentum in ``[0, 1]``).

    Examples
    --------
    >>> encoder = nn.Linear(4, 2)
    >>> key_encoder = MomentumEncoder(encoder, CosineMomentumSchedule(total=10))
    >>> m = key_encoder.update(progress=0.5)   # after each optimiser step
    >>> keys = key_encoder(torch.randn(3, 4))  # no grad
    """

    online: nn.Module
    target: nn.Module

    def __init__(self, module: nn.Module, schedule: CosineMomentumSchedule) -> None:
        super().__init__()
        if not isinstance(module, nn.Module):
            raise TypeError(f"module must be an nn.Module, got {type(module).__name__}")
        if not callable(schedule):
            raise TypeError(
                "schedule must be a CosineMomentumSchedule (a callable from progress to "
                f"momentum), got {type(schedule).__name__}"
            )
        self.schedule = schedule
        self.__dict__["online"] = module  # referenced, not a submodule
        self.target = copy.deepcopy(module)
        self.target.requires_grad_(False)

    @torch.no_grad()
    def update(self, progress: float) -> float:
        """Take one EMA step at training ``progress``; return the momentum used."""
        momentum = float(self.schedule(progress))
        if not 0.0 <= momentum <= 1.0:
            raise ValueError(f"the schedule gave a momentum of {momentum}, outside [0, 1]")
        online, target = self.online, self.target
        online_params: list[Tensor] = list(online.parameters())
        target_params: list[Tensor] = list(target.parameters())
        online_buffers, target_buffers = list(online.buffers()), list(target.buffers())
        if len(online_params) != len(target_params) or len(online_buffers) != len(target_buffers):
            raise RuntimeError(
                "the online module's structure changed since MomentumEncoder was built"
            )
        # every pair checked before the copy moves, so that a failed update changes nothing
        pairs = zip(online_params + online_buffers, target_params + target_buffers, strict=True)
        for online_tensor, target_tensor in pairs:
            if online_tensor.shape != target_tensor.shape or (
                online_tensor.device != target_tensor.device
            ):
                raise RuntimeError(
                    "the online module changed since MomentumEncoder was built: a tensor of "
                    f"shape {tuple(target_tensor.shape)} on {target_tensor.device} is now "
                    f"{tuple(online_tensor.shape)} on {online_tensor.device} (move the model "
                    "that owns both)"
                )
        if target_params:
            torch._foreach_mul_(target_params, momentum)
            torch._foreach_add_(target_params, online_params, alpha=1.0 - momentum)
        for target_buffer, online_buffer in zip(target_buffers, online_buffers, strict=True):
            target_buffer.copy_(online_buffer)
        return momentum

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        """Run the momentum copy without building a graph."""
        with torch.no_grad():
            return self.target(*args, **kwargs)
