"""The augmenter's view of QCNet's real input (no import of QCNet: its field conventions only)."""

from __future__ import annotations

from typing import Any

import torch

from ..augment import AugmentedView
from ..checks import check_count, check_dt, check_non_negative

__all__ = ["qcnet_view"]


def qcnet_view(
    data: Any, view: AugmentedView, *, historical_steps: int = 50, dt: float = 0.1,
    min_speed: float = 0.5,
) -> Any:  # fmt: skip
    r"""A copy of QCNet's ``HeteroData`` whose agents' history is the augmented one, in every
    per-step field QCNet's agent encoder reads.

    With $p_t$ = ``view.traj`` and $v_t$ = ``view.valid`` for $t < T_h$:

    * ``position[:, :T_h, :2]`` $= p_t$ (the scene frame);
    * ``valid_mask[:, :T_h]`` $= v_t \wedge v_{t-1}$, ``valid_mask[:, 0]`` False (QCNet's
      vector representation: a step is valid when it and the previous one are);
    * ``velocity[:, :T_h, :2]`` $= (p_t - p_{t-1}) / \Delta t$ where ``valid_mask``, else 0
      (and at step 0 that of step 1);
    * ``heading[:, :T_h]`` the direction of that velocity where the speed is at least
      ``min_speed``, else the original heading (a standing agent keeps its orientation).

    Parameters
    ----------
    data : HeteroData
        QCNet's batch (``clone()``, ``data["agent"][...]``).
    view : AugmentedView
        `AttributeGuidedAugmenter` applied to ``data["agent"]["position"][:, :T_h, :2]``
        with validity ``data["agent"]["valid_mask"][:, :T_h]``.
    historical_steps, dt, min_speed
        $T_h$ (QCNet on Argoverse 2: 50), seconds between steps (0.1) and the speed (m/s)
        below which the heading is kept.

    Returns
    -------
    HeteroData
        The copy, for ``encoder(view)`` and the momentum copy's ``key``.
    """
    h = check_count("historical_steps", historical_steps)
    agent = data["agent"]
    n = agent["position"].shape[0]
    if view.traj.shape != (n, h, 2) or view.valid.shape != (n, h):
        raise ValueError(
            f"view must hold ({n}, {h}, 2) positions of the history, got {tuple(view.traj.shape)}"
        )
    dt = check_dt(dt)
    min_speed = check_non_negative("min_speed", min_speed, " m/s")
    copy = data.clone()
    agent = copy["agent"]
    traj, valid = view.traj.to(agent["position"].dtype), view.valid
    position = agent["position"].clone()
    position[:, :h, :2] = traj
    valid_mask = agent["valid_mask"].clone()
    steps = valid[:, 1:] & valid[:, :-1]
    valid_mask[:, 0] = False
    valid_mask[:, 1:h] = steps
    velocity = agent["velocity"].clone()
    moved = (traj[:, 1:] - traj[:, :-1]) / dt * steps.unsqueeze(-1)
    velocity[:, 1:h, :2] = moved
    velocity[:, 0, :2] = moved[:, 0]
    heading = agent["heading"].clone()
    speed = velocity[:, :h, :2].norm(dim=-1)
    turned = torch.atan2(velocity[:, :h, 1], velocity[:, :h, 0])
    heading[:, :h] = torch.where(speed >= min_speed, turned, heading[:, :h])
    agent["position"], agent["valid_mask"] = position, valid_mask
    agent["velocity"], agent["heading"] = velocity, heading
    return copy
