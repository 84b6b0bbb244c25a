r"""The predictor's input: every agent of a scene encoded once, in its own frame (HiVT's way).

`AgentSamples` holds each target with its surroundings in the target's frame, so a window's
agents appear once per target beside them (up to 1 + 16 tracks per target). `Scenes` finds
each agent and each lane node once (by `AgentSamples.agent_keys` and `LaneGraph.keys`), puts
each agent's observed track in its own frame (origin at its last observed position, $+x$
along its heading) and keeps, per target token, only the pose of that agent or node in the
target's frame (and, for an agent, its last step in that frame: how it moves relative to the
target, as HiVT's edge features). The predictor then encodes each agent and lane node once
per batch, and every target reads them through these relative poses, which are invariant to
rotations and translations of the world: a target's prediction does not depend on which
window-mate's frame an agent's track was read in.

The agent heading: a target's is its sample's (`AgentSamples.heading`); any other agent's is
the direction of its last observed step when both ends are valid and it is longer than
1e-6 m, else the world's $+x$ (the rule of an ETH/UCY target that did not move).

`Scenes.batch` gives the flat batch of a set of targets (`SceneBatch`): the distinct agents
they see, and for each target the indices and poses of its tokens, the dense form of HiVT's
``edge_index`` restricted to the neighbours the data kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from longtail_contrast.attributes import last_valid_step
from longtail_contrast.checks import check_count

from .samples import AgentSamples, LaneGraph

__all__ = ["LaneBatch", "SceneBatch", "Scenes", "point_at"]

_MOVING = 1e-6  # metres: a shorter last step gives no heading


class LaneBatch(NamedTuple):
    """The lane nodes a batch of targets sees, each once.

    Attributes
    ----------
    nodes : int
        $V$, the number of distinct nodes.
    edges : Tensor
        ``(2, E)`` int64 ``(sender, receiver)`` node pairs along the lanes (self loops are
        added by the encoder).
    edge_pose : Tensor
        ``(E, 4)`` the sender's pose in the receiver's frame: ``(x, y, cos, sin)``.
    tokens : Tensor
        ``(N, L)`` int64 the node behind each of a target's lane tokens, -1 = none.
    pose : Tensor
        ``(N, L, 4)`` each token's node pose in the target's frame.
    """

    nodes: int
    edges: Tensor
    edge_pose: Tensor
    tokens: Tensor
    pose: Tensor


class SceneBatch(NamedTuple):
    """What `SAILPredictor` reads for ``N`` targets: the ``U`` distinct agents they see.

    Attributes
    ----------
    agents : Tensor
        ``(U, T_h, 2)`` each agent's observed positions in its own frame (zeros where
        invalid); a target's own frame is its sample's frame.
    agents_valid : Tensor
        ``(U, T_h)`` bool.
    targets : Tensor
        ``(N,)`` int64 the agent of each target.
    neighbours : Tensor
        ``(N, A)`` int64 the agents each target attends to, -1 = none.
    pose : Tensor
        ``(N, A, 6)`` each neighbour in the target's frame: its origin ``(x, y)``, its
        heading ``(cos, sin)`` and its last observed step ``(dx, dy)`` (zero unless both of
        its ends are valid).
    lanes : LaneBatch or None
        The lane nodes; ``None`` without a map.
    """

    agents: Tensor
    agents_valid: Tensor
    targets: Tensor
    neighbours: Tensor
    pose: Tensor
    lanes: LaneBatch | None = None

    @property
    def history(self) -> Tensor:
        """``(N, T_h, 2)`` the targets' own tracks."""
        return self.agents[self.targets]

    @property
    def history_valid(self) -> Tensor:
        """``(N, T_h)`` bool."""
        return self.agents_valid[self.targets]


def _pose(position: Tensor, direction: Tensor) -> Tensor:
    """``(..., 4)`` pose ``(x, y, cos, sin)`` from a position and a direction ``(..., 2)`` of
    any length in the same frame (a zero direction gives $+x$)."""
    length = torch.linalg.vector_norm(direction, dim=-1, keepdim=True)
    unit = direction / length.clamp(min=1e-30)
    unit = torch.where(
        length > 0, unit, torch.tensor([1.0, 0.0], dtype=unit.dtype, device=unit.device)
    )
    return torch.cat([position, unit], dim=-1)


def point_at(points: Tensor, index: Tensor) -> Tensor:
    """``points (..., T, 2)`` at step ``index (...,)`` (clamped to 0) → ``(..., 2)``."""
    pick = index.clamp(min=0)[..., None, None].expand(*index.shape, 1, 2)
    return points.gather(-2, pick).squeeze(-2)


def _to_own_frame(track: Tensor, origin: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """``track (..., T, 2)`` → the frame with ``origin (..., 2)`` and heading ``(cos, sin)``."""
    dx = track[..., 0] - origin[..., None, 0]
    dy = track[..., 1] - origin[..., None, 1]
    c, s = cos[..., None], sin[..., None]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy], dim=-1)


def _distinct(keys: Tensor) -> tuple[Tensor, Tensor]:
    """``keys (S,)`` int64 → ``(first, inverse)``: the position of each distinct key's first
    occurrence, and each entry's distinct index."""
    unique, inverse = torch.unique(keys, return_inverse=True)
    positions = torch.arange(keys.shape[0], device=keys.device)
    first = torch.full((unique.shape[0],), keys.shape[0], dtype=torch.long, device=keys.device)
    first = first.scatter_reduce(0, inverse, positions, reduce="amin")
    return first, inverse


@dataclass(frozen=True)
class _Lanes:
    """Every distinct lane node of a split, its edges, and each target's lane tokens."""

    nodes: int
    edges: Tensor  # (2, E) sender, receiver
    edge_pose: Tensor  # (E, 4)
    tokens: Tensor  # (N, L)
    pose: Tensor  # (N, L, 4)

    @classmethod
    def from_graph(cls, lanes: LaneGraph) -> _Lanes:
        nodes = lanes.nodes
        n, length = nodes.shape[:2]
        device = nodes.device
        valid = (
            torch.ones(n, length, dtype=torch.bool, device=device)
            if lanes.valid is None
            else lanes.valid
        )
        keys = torch.arange(n * length, device=device).view(n, length)
        if lanes.keys is not None:
            keys = lanes.keys
        pose = _pose(nodes[..., :2], nodes[..., 2:4])
        first, inverse = _distinct(keys[valid])
        tokens = torch.full((n, length), -1, dtype=torch.long, device=device)
        tokens[valid] = inverse
        allowed = valid.unsqueeze(1) & valid.unsqueeze(2)
        if lanes.adjacency is not None:
            allowed = allowed & lanes.adjacency
        allowed = allowed & ~torch.eye(length, dtype=torch.bool, device=device)
        sample, receiver, sender = allowed.nonzero(as_tuple=True)
        pairs = torch.stack([tokens[sample, sender], tokens[sample, receiver]])
        count = int(first.shape[0])
        edge_first, _ = _distinct(pairs[1] * max(count, 1) + pairs[0])
        pairs = pairs[:, edge_first]
        sample, sender, receiver = sample[edge_first], sender[edge_first], receiver[edge_first]
        # the sender's pose in the receiver's frame, read in the frame of the target that
        # holds both (any such target gives the same, up to rounding)
        to = pose[sample, receiver]
        at = pose[sample, sender]
        gap = at[:, :2] - to[:, :2]
        c, s = to[:, 2], to[:, 3]
        x = c * gap[:, 0] + s * gap[:, 1]
        y = -s * gap[:, 0] + c * gap[:, 1]
        cos = at[:, 2] * c + at[:, 3] * s
        sin = at[:, 3] * c - at[:, 2] * s
        edge_pose = torch.stack([x, y, cos, sin], dim=-1)
        return cls(count, pairs, edge_pose, tokens, pose * valid.unsqueeze(-1))

    def batch(self, indices: Tensor) -> LaneBatch:
        tokens = self.tokens[indices]
        used = tokens >= 0
        distinct = torch.unique(tokens[used])
        local = torch.full((self.nodes,), -1, dtype=torch.long, device=tokens.device)
        local[distinct] = torch.arange(distinct.shape[0], device=tokens.device)
        remapped = torch.where(used, local[tokens.clamp(min=0)], -1)
        ends = local[self.edges]
        keep = (ends >= 0).all(dim=0)
        return LaneBatch(
            int(distinct.shape[0]),
            ends[:, keep],
            self.edge_pose[keep],
            remapped,
            self.pose[indices],
        )


@dataclass(frozen=True)
class Scenes:
    """Every distinct agent and lane node of a set of samples, for `SceneBatch` es.

    Build it once per split with `from_samples`; `batch` then assembles any set of its
    targets in a few gathers.

    Attributes
    ----------
    agents : Tensor
        ``(U, T_h, 2)`` each distinct agent's observed track in its own frame.
    agents_valid : Tensor
        ``(U, T_h)`` bool.
    targets : Tensor
        ``(N,)`` int64 the agent of each sample.
    neighbours : Tensor
        ``(N, A)`` int64 the agent of each neighbour slot, -1 where the slot is empty or
        the neighbour was never observed.
    pose : Tensor
        ``(N, A, 6)`` each neighbour's origin, heading and last step in its target's frame
        (`SceneBatch.pose`).
    scene : Tensor
        ``(N,)`` int64 the scene of each sample (`AgentSamples.scene`; without it, its
        index).
    """

    agents: Tensor
    agents_valid: Tensor
    targets: Tensor
    neighbours: Tensor
    pose: Tensor
    scene: Tensor
    lanes: _Lanes | None = None

    def __len__(self) -> int:
        return self.targets.shape[0]

    @classmethod
    def from_samples(cls, samples: AgentSamples) -> Scenes:
        """The distinct agents of ``samples`` (by ``agent_keys``; without them every slot is
        an agent of its own) and their poses."""
        steps = samples.history.shape[1]
        n = len(samples)
        device = samples.history.device
        tracks, tracks_valid = samples.observed_neighbours  # (N, A, T_h, ...)
        a = tracks.shape[1]
        keys = samples.agent_keys
        if keys is None:
            keys = torch.arange(n * (1 + a), device=device).view(n, 1 + a)
        observed = torch.cat(
            [torch.ones(n, 1, dtype=torch.bool, device=device), tracks_valid.any(dim=-1)], 1
        )
        present = observed & (keys >= 0)  # (N, 1 + A)

        # each neighbour slot's origin and heading in its target's frame
        last = last_valid_step(tracks_valid)  # (N, A)
        origin = point_at(tracks, last)
        before = point_at(tracks, last - 1)
        both = (last >= 1) & tracks_valid.gather(-1, (last - 1).clamp(min=0)[..., None])[..., 0]
        step = torch.where(both.unsqueeze(-1), origin - before, 0.0)
        moving = torch.linalg.vector_norm(step, dim=-1) > _MOVING
        # not moving: the world's +x, i.e. minus the target's heading in its frame
        target_heading = samples.heading.to(tracks.dtype)
        world_x = torch.stack([torch.cos(target_heading), -torch.sin(target_heading)], -1)
        direction = torch.where(moving.unsqueeze(-1), step, world_x.unsqueeze(1))
        slot_pose = _pose(origin, direction)  # (N, A, 4)

        # the first occurrence of each agent reads its track; targets (column 0) come first
        order = present.t()  # column-major: every target slot before any neighbour slot
        flat_keys = keys.t()[order]
        first, inverse = _distinct(flat_keys)
        column, row = order.nonzero(as_tuple=True)
        column, row = column[first], row[first]
        own = torch.zeros(first.shape[0], steps, 2, dtype=tracks.dtype, device=device)
        own_valid = torch.zeros(first.shape[0], steps, dtype=torch.bool, device=device)
        is_target = column == 0
        own[is_target] = samples.history[row[is_target]]
        own_valid[is_target] = samples.history_valid[row[is_target]]
        other = ~is_target
        r, c = row[other], column[other] - 1
        pose = slot_pose[r, c]
        local = _to_own_frame(tracks[r, c], pose[:, :2], pose[:, 2], pose[:, 3])
        own[other] = local * tracks_valid[r, c].unsqueeze(-1)
        own_valid[other] = tracks_valid[r, c]

        index = torch.full((1 + a, n), -1, dtype=torch.long, device=device)
        index[order] = inverse
        index = index.t()  # (N, 1 + A)
        # a neighbour that is a target elsewhere keeps that target's heading
        world = torch.zeros(first.shape[0], dtype=tracks.dtype, device=device)
        world[other] = torch.atan2(pose[:, 3], pose[:, 2]) + target_heading[r]
        world[is_target] = target_heading[row[is_target]]
        agent_heading = world[index[:, 1:].clamp(min=0)] - target_heading.unsqueeze(1)
        heading_vector = torch.stack([torch.cos(agent_heading), torch.sin(agent_heading)], -1)
        neighbour_pose = torch.cat([slot_pose[..., :2], heading_vector, step], dim=-1)
        neighbours = index[:, 1:]
        neighbour_pose = neighbour_pose * (neighbours >= 0).unsqueeze(-1)
        lanes = None if samples.lanes is None else _Lanes.from_graph(samples.lanes)
        scene = torch.arange(n, device=device) if samples.scene is None else samples.scene
        return cls(own, own_valid, index[:, 0], neighbours, neighbour_pose, scene, lanes)

    def order(
        self, generator: torch.Generator | None = None, *, scene_targets: int | None = None
    ) -> Tensor:
        """``(N,)`` every sample once, the samples of a scene in runs of at most
        ``scene_targets`` (``None``: the whole scene), so that a batch cut from the order
        encodes each run's agents once.

        Without ``generator``: the scenes in the order of their ids, each whole, samples in
        their order (for inference). With it: a random order of the samples within each
        scene, cut into runs, and the runs in a random order (for an epoch): a batch then
        holds several scenes instead of one or two crowded ones.
        """
        if scene_targets is not None:
            scene_targets = check_count("scene_targets", scene_targets)
        inverse = torch.unique(self.scene, return_inverse=True)[1]
        device = self.scene.device
        if generator is None:
            return torch.sort(inverse, stable=True).indices
        shuffled = torch.randperm(len(self), generator=generator).to(device)
        grouped = shuffled[torch.sort(inverse[shuffled], stable=True).indices]
        scene = inverse[grouped]
        if scene_targets is None:
            run = scene
        else:  # the position of each sample within its scene, then its run
            starts = torch.ones_like(scene, dtype=torch.bool)
            starts[1:] = scene[1:] != scene[:-1]
            steps = torch.arange(len(scene), device=device)
            first = torch.cummax(torch.where(starts, steps, 0), dim=0).values
            within = (steps - first) // scene_targets
            run = torch.unique(scene * len(scene) + within, return_inverse=True)[1]
        count = int(run.max()) + 1 if len(run) else 0
        rank = torch.randperm(count, generator=generator).to(device)
        return grouped[torch.sort(rank[run], stable=True).indices]

    def batch(self, indices: Tensor | None = None) -> SceneBatch:
        """The `SceneBatch` of the samples at ``indices`` (``(B,)`` int64; all by default):
        only the agents those targets see, each once."""
        if indices is None:
            indices = torch.arange(len(self), device=self.targets.device)
        targets, neighbours = self.targets[indices], self.neighbours[indices]
        seen = torch.cat([targets, neighbours[neighbours >= 0]])
        distinct, inverse = torch.unique(seen, return_inverse=True)
        local_neighbours = torch.full_like(neighbours, -1)
        local_neighbours[neighbours >= 0] = inverse[targets.shape[0] :]
        return SceneBatch(
            self.agents[distinct],
            self.agents_valid[distinct],
            inverse[: targets.shape[0]],
            local_neighbours,
            self.pose[indices],
            None if self.lanes is None else self.lanes.batch(indices),
        )
