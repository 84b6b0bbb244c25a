"""The one batch format of the SAIL example, shared by every data source.

`AgentSamples` holds target agents in their own agent frame (origin at the current position,
heading along +x, +y to the left), each with its neighbours over the whole window and,
where the source has a map, its lane graph. `EthUcySource.samples()` and
`NuScenesSource.samples()` both return it; `long_tail_attributes` turns it into the three
long-tail attributes and the state category of each sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import torch
from torch import Tensor

from longtail_contrast.attributes import (
    collision_risk,
    constant_velocity,
    prediction_error,
    state_category,
    state_complexity,
)

__all__ = [
    "AgentSamples",
    "LaneGraph",
    "LongTailAttributes",
    "keep_nearest",
    "long_tail_attributes",
    "to_frame",
]


class LaneGraph(NamedTuple):
    """A lane graph per target, in its agent frame.

    Attributes
    ----------
    nodes : Tensor
        ``(N, L, 4)`` node ``(x, y, cos, sin)``: its position and the lane's direction.
    adjacency : Tensor, optional
        ``(N, L, L)`` bool, True where node ``i`` may attend to node ``j`` (self loops are
        always added). ``None`` means a dense graph.
    valid : Tensor, optional
        ``(N, L)`` bool, True = real node (padding is False). ``None`` means all valid.
    keys : Tensor, optional
        ``(N, L)`` int64 one id per map node (the same node beside two targets has the same
        key), so that `scenes.Scenes` encodes it once; ``None``: every slot is a node of
        its own.
    """

    nodes: Tensor
    adjacency: Tensor | None = None
    valid: Tensor | None = None
    keys: Tensor | None = None


@dataclass(frozen=True)
class AgentSamples:
    """Target agents with their scene context, each in its agent frame; metres.

    Attributes
    ----------
    history : Tensor
        ``(N, T_h, 2)`` observed positions, oldest first; the last one is the current
        position, the origin ``(0, 0)``.
    history_valid : Tensor
        ``(N, T_h)`` bool; the current step is always valid.
    future : Tensor
        ``(N, T_f, 2)`` future positions (zeros where invalid).
    future_valid : Tensor
        ``(N, T_f)`` bool.
    neighbours : Tensor
        ``(N, A, T_h + T_f, 2)`` other agents over the whole window (zeros where absent).
        The model sees only the first ``T_h`` steps; the attributes use all of them.
    neighbours_valid : Tensor
        ``(N, A, T_h + T_f)`` bool.
    origin : Tensor
        ``(N, 2)`` the current position in world coordinates.
    heading : Tensor
        ``(N,)`` the agent frame's +x direction in world coordinates, radians.
    dt : float
        Seconds between steps.
    tokens : tuple[str, ...]
        One id per sample (nuScenes ``"{instance}_{sample}"``, ETH/UCY ``"file:frame:id"``).
    lanes : LaneGraph, optional
        Lane nodes ``(N, L, 4)`` = ``(x, y, cos, sin)`` of the lane direction in the agent
        frame, their adjacency ``(N, L, L)`` and validity ``(N, L)``; ``None`` without a map.
    scene : Tensor, optional
        ``(N,)`` int64 the scene (window, keyframe) of each target: training batches keep a
        scene's targets together, so that their agents are encoded once. ``None``: every
        target is a scene of its own.
    agent_keys : Tensor, optional
        ``(N, 1 + A)`` int64 one id per agent of the source: the target's, then each
        neighbour slot's (-1 = empty), the same id wherever the agent appears, so that
        `scenes.Scenes` encodes it once; ``None``: every slot is an agent of its own.
    """

    history: Tensor
    history_valid: Tensor
    future: Tensor
    future_valid: Tensor
    neighbours: Tensor
    neighbours_valid: Tensor
    origin: Tensor
    heading: Tensor
    dt: float
    tokens: tuple[str, ...]
    lanes: LaneGraph | None = None
    scene: Tensor | None = None
    agent_keys: Tensor | None = None

    def __post_init__(self) -> None:
        n, steps_h, _ = self.history.shape
        steps_f = self.future.shape[1]
        expected = {
            "history": (n, steps_h, 2),
            "history_valid": (n, steps_h),
            "future": (n, steps_f, 2),
            "future_valid": (n, steps_f),
            "origin": (n, 2),
            "heading": (n,),
        }
        for name, shape in expected.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(f"{name} must be {shape}, got {tuple(getattr(self, name).shape)}")
        width = self.neighbours.shape[1] if self.neighbours.dim() == 4 else -1
        if tuple(self.neighbours.shape) != (n, width, steps_h + steps_f, 2):
            raise ValueError(
                f"neighbours must be (N, A, T_h + T_f, 2) = ({n}, A, {steps_h + steps_f}, 2), "
                f"got {tuple(self.neighbours.shape)}"
            )
        if tuple(self.neighbours_valid.shape) != tuple(self.neighbours.shape[:3]):
            raise ValueError("neighbours_valid must match neighbours' first three dimensions")
        if len(self.tokens) != n:
            raise ValueError(f"tokens must hold {n} ids, got {len(self.tokens)}")
        if not float(self.dt) > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")
        for name, shape in (("scene", (n,)), ("agent_keys", (n, 1 + width))):
            value = getattr(self, name)
            if value is not None and (value.dtype != torch.int64 or tuple(value.shape) != shape):
                raise ValueError(f"{name} must be an int64 {shape} tensor or None")

    def __len__(self) -> int:
        return self.history.shape[0]

    @property
    def track(self) -> Tensor:
        """``(N, T_h + T_f, 2)`` history and future in one track."""
        return torch.cat([self.history, self.future], dim=1)

    @property
    def track_valid(self) -> Tensor:
        """``(N, T_h + T_f)`` bool."""
        return torch.cat([self.history_valid, self.future_valid], dim=1)

    @property
    def observed_neighbours(self) -> tuple[Tensor, Tensor]:
        """The model's neighbour input: ``(N, A, T_h, 2)`` positions and their validity."""
        steps = self.history.shape[1]
        return self.neighbours[:, :, :steps], self.neighbours_valid[:, :, :steps]

    def select(self, indices: Tensor) -> AgentSamples:
        """The samples at ``indices`` (a ``(B,)`` int64 tensor)."""
        lanes = None
        if self.lanes is not None:
            lanes = LaneGraph(*(None if part is None else part[indices] for part in self.lanes))
        tensors = {
            item.name: getattr(self, item.name)[indices]
            for item in fields(self)
            if isinstance(getattr(self, item.name), Tensor)
        }
        tokens = tuple(self.tokens[i] for i in indices.tolist())
        return replace(self, **tensors, tokens=tokens, lanes=lanes)

    @staticmethod
    def concatenate(parts: Sequence[AgentSamples]) -> AgentSamples:
        """One batch of several, neighbours and lane nodes padded to the widest part."""
        if not parts:
            raise ValueError("concatenate needs at least one part")
        if len({part.dt for part in parts}) != 1:
            raise ValueError("parts must share dt")
        width = max(part.neighbours.shape[1] for part in parts)
        lanes = None
        if all(part.lanes is not None for part in parts):
            nodes = max(part.lanes.nodes.shape[1] for part in parts)
            lanes = LaneGraph(
                torch.cat([_pad(p.lanes.nodes, 1, nodes) for p in parts]),
                _cat_or_none([_pad(_pad(p.lanes.adjacency, 1, nodes), 2, nodes) for p in parts]),
                _cat_or_none([_pad(p.lanes.valid, 1, nodes) for p in parts]),
                _cat_or_none([_pad(p.lanes.keys, 1, nodes, -1) for p in parts]),
            )
        elif any(part.lanes is not None for part in parts):
            raise ValueError("either every part or none has lanes")
        return AgentSamples(
            torch.cat([p.history for p in parts]),
            torch.cat([p.history_valid for p in parts]),
            torch.cat([p.future for p in parts]),
            torch.cat([p.future_valid for p in parts]),
            torch.cat([_pad(p.neighbours, 1, width) for p in parts]),
            torch.cat([_pad(p.neighbours_valid, 1, width) for p in parts]),
            torch.cat([p.origin for p in parts]),
            torch.cat([p.heading for p in parts]),
            parts[0].dt,
            sum((p.tokens for p in parts), ()),
            lanes,
            _cat_or_none([p.scene for p in parts]),
            _cat_or_none([_pad(p.agent_keys, 1, 1 + width, -1) for p in parts]),
        )


def to_frame(points: Tensor, origin: Tensor, heading: Tensor) -> Tensor:
    """World points into each sample's agent frame.

    Parameters
    ----------
    points : Tensor
        ``(N, ..., 2)`` world coordinates.
    origin : Tensor
        ``(N, 2)``.
    heading : Tensor
        ``(N,)`` radians; becomes +x.

    Returns
    -------
    Tensor
        ``(N, ..., 2)``: $R(-\\theta)(p - o)$.
    """
    cos, sin = torch.cos(heading), torch.sin(heading)
    shape = (points.shape[0],) + (1,) * (points.dim() - 2)
    dx = points[..., 0] - origin[:, 0].view(shape)
    dy = points[..., 1] - origin[:, 1].view(shape)
    cos, sin = cos.view(shape), sin.view(shape)
    return torch.stack([cos * dx + sin * dy, -sin * dx + cos * dy], dim=-1)


def keep_nearest(
    track: Tensor,
    track_valid: Tensor,
    others: Tensor,
    others_valid: Tensor,
    count: int,
    observed: int,
) -> tuple[Tensor, Tensor, Tensor]:
    """Keep the ``count`` neighbours that came closest to the target while it was observed.

    Only the observed steps rank them: the choice is part of the model's input, so it must
    not depend on the future. Near agents are what the model should attend to and what
    drives the collision risk, so dropping the far ones changes little while it bounds the
    cost of a crowded scene (ETH/UCY's univ has up to 92 pedestrians in a window).

    Parameters
    ----------
    track, track_valid : Tensor
        ``(N, T, 2)`` and ``(N, T)``: the target.
    others, others_valid : Tensor
        ``(N, A, T, 2)`` and ``(N, A, T)``: its neighbours.
    count : int
        How many to keep (>= 0).
    observed : int
        The number of observed steps, ``T_h`` (the first ones of ``T``).

    Returns
    -------
    tuple[Tensor, Tensor, Tensor]
        ``(N, min(A, count), T, 2)``, the matching validity, nearest first, and
        ``(N, min(A, count))`` int64 the slot each came from in ``others``.
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    seen = others_valid[:, :, :observed] & track_valid[:, None, :observed]
    gap = others[:, :, :observed] - track[:, None, :observed]
    distance = torch.linalg.vector_norm(gap, dim=-1)
    closest = torch.where(seen, distance, torch.inf).amin(dim=-1)  # (N, A)
    # neighbours not seen yet (they appear in the future) come last, in their given order
    order = closest.argsort(dim=1, stable=True)[:, :count]
    pick = order[:, :, None, None].expand(-1, -1, *others.shape[2:])
    return others.gather(1, pick), others_valid.gather(1, pick[..., 0]), order


@dataclass(frozen=True)
class LongTailAttributes:
    """The long-tail attributes of each sample (SAIL §3.3).

    Attributes
    ----------
    values : Tensor
        ``(N, 3)`` raw $(y_e, y_r, y_s)$: the baseline's FDE (m), the inverse TTC (1/s) and
        the state complexity.
    categories : Tensor
        ``(N,)`` int64 `StateCategory` of the whole track.
    """

    values: Tensor
    categories: Tensor

    def select(self, indices: Tensor) -> LongTailAttributes:
        """The attributes of the samples at ``indices``."""
        return LongTailAttributes(self.values[indices], self.categories[indices])

    @property
    def prediction_error(self) -> Tensor:
        return self.values[:, 0]

    @property
    def collision_risk(self) -> Tensor:
        return self.values[:, 1]


def long_tail_attributes(
    samples: AgentSamples, baseline_fde: Tensor | None = None
) -> LongTailAttributes:
    """$y_e$, $y_r$, $y_s$ and the state category of every sample.

    Parameters
    ----------
    samples : AgentSamples
        The samples.
    baseline_fde : Tensor, optional
        ``(N,)`` another model's per-sample minFDE for $y_e$ (see `baselines.load_fde`);
        by default the constant-velocity baseline's FDE.
    """
    steps_f = samples.future.shape[1]
    if baseline_fde is None:
        baseline = constant_velocity(samples.history, steps_f, samples.history_valid)
        baseline_fde = prediction_error(baseline, samples.future, samples.future_valid)
    elif tuple(baseline_fde.shape) != (len(samples),):
        raise ValueError(f"baseline_fde must be ({len(samples)},), got {tuple(baseline_fde.shape)}")
    track, valid = samples.track, samples.track_valid
    risk = collision_risk(
        track, samples.neighbours, samples.dt, valid, others_valid=samples.neighbours_valid
    )
    complexity = state_complexity(track, samples.dt, valid)
    values = torch.stack([baseline_fde.to(risk.dtype), risk, complexity], dim=1)
    return LongTailAttributes(values, state_category(track, samples.dt, valid))


def _pad(tensor: Tensor | None, dim: int, size: int, value: int = 0) -> Tensor | None:
    """Pad ``dim`` of ``tensor`` with ``value`` (zero/False by default) up to ``size``."""
    if tensor is None or tensor.shape[dim] == size:
        return tensor
    shape = list(tensor.shape)
    shape[dim] = size - tensor.shape[dim]
    return torch.cat([tensor, tensor.new_full(shape, value)], dim=dim)


def _cat_or_none(tensors: Sequence[Tensor | None]) -> Tensor | None:
    """The parts concatenated when every one is given, ``None`` when none is."""
    if all(tensor is None for tensor in tensors):
        return None
    if any(tensor is None for tensor in tensors):
        raise ValueError("either every part or none has each optional field")
    return torch.cat(list(tensors))  # type: ignore[arg-type]
