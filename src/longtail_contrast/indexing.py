"""Dataset-wide ids for flat agents (PyG's ``batch`` convention), for EFC's memory bank.

`agent_indices` gives agent ``j`` of scene ``s`` the id ``s * max_agents + j``: simple, but a
bank of ``num_scenes × max_agents`` rows, most of them for padding slots when scenes vary in
size (Waymo Open Motion: up to 128 agents, far fewer in most scenes). `AgentIndexMap` gives it
``offsets[s] + j`` with ``offsets`` the running sum of the scenes' agent counts, so only agents
that exist take a row.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from ._state import LoadsWhole
from .checks import check_count, check_labels, check_valid

__all__ = ["AgentIndexMap", "agent_indices"]

_INT64_MAX = 2**63 - 1


def _positions(batch: Tensor, scene_indices: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor]:
    """The position of each agent among the valid agents of its graph, and the mask."""
    check_labels("batch", batch, None)
    check_labels("scene_indices", scene_indices, None)
    n = batch.shape[0]
    mask = check_valid("valid", valid, (n,), batch.device)
    graphs = scene_indices.shape[0]
    if n and (int(batch.min()) < 0 or int(batch.max()) >= graphs):
        raise ValueError(f"batch must lie in [0, {graphs}), the graphs given")
    if graphs and int(scene_indices.min()) < 0:
        raise ValueError(
            f"scene_indices must be dataset indices >= 0, got {int(scene_indices.min())}"
        )
    order = torch.argsort(batch, stable=True)
    running = mask.long()[order].cumsum(0)
    first = torch.zeros(graphs, dtype=torch.long, device=batch.device)
    first[1:] = torch.bincount(batch[mask], minlength=graphs).cumsum(0)[:-1]
    position = torch.empty_like(batch)
    position[order] = running - 1 - first[batch[order]]
    return position, mask


def agent_indices(
    batch: Tensor, scene_indices: Tensor, max_agents: int, valid: Tensor | None = None
) -> Tensor:
    """Stable dataset-wide ids for flat agents (PyG's ``batch`` convention).

    Agent ``j`` of scene ``s`` (its position among the agents with ``batch == b`` for the
    ``b`` with ``scene_indices[b] == s``) gets ``s * max_agents + j``: the same id in every
    epoch as long as a scene lists its agents in the same order.

    Parameters
    ----------
    batch : Tensor
        ``(N,)`` int64 graph index of each agent, ``0 <= batch < B`` (PyG's ``data.batch``).
    scene_indices : Tensor
        ``(B,)`` int64 dataset index of each graph of the batch (e.g. ``data.idx``).
    max_agents : int
        An upper bound on the agents of one scene.
    valid : Tensor, optional
        ``(N,)`` bool; only valid agents are counted (so padding agents never shift ids); the
        ids of invalid agents are ``-1``.

    Returns
    -------
    Tensor
        ``(N,)`` int64; use ``num_samples = num_scenes * max_agents`` for the objective (or
        `AgentIndexMap` for a bank without padding rows).
    """
    max_agents = check_count("max_agents", max_agents)
    position, mask = _positions(batch, scene_indices, valid)
    largest = _INT64_MAX // max_agents - 1
    if scene_indices.numel() and int(scene_indices.max()) > largest:
        raise ValueError(
            f"scene_indices up to {int(scene_indices.max())} times max_agents={max_agents} "
            f"overflow int64 ids: scene indices must be <= {largest}"
        )
    if bool(mask.any()) and int(position[mask].max()) >= max_agents:
        raise ValueError(f"a scene has more than max_agents={max_agents} valid agents")
    ids = scene_indices.to(batch.device)[batch] * max_agents + position
    return torch.where(mask, ids, torch.full_like(ids, -1))


class AgentIndexMap(LoadsWhole):
    """Compact dataset-wide ids for flat agents: agent ``j`` of scene ``s`` gets
    ``offsets[s] + j``, so that a bank of ``num_samples = sum(agent_counts)`` rows holds only
    agents that exist.

    Parameters
    ----------
    agent_counts : Tensor or sequence of int
        ``(S,)`` the number of agents (the valid ones, as counted by `forward`) of each scene
        of the dataset, by dataset index (e.g. each processed scene's ``num_nodes``).

    Attributes
    ----------
    offsets : Tensor
        ``(S + 1,)`` int64 running sum of the counts: a buffer, so the map is in every
        checkpoint of a module that holds it and a resumed run keeps the ids it was trained
        with (a checkpoint of another number of scenes refuses to load).

    Examples
    --------
    >>> ids = AgentIndexMap([3, 1, 2])  # three scenes: 6 rows, not 3 x max_agents
    >>> ids.num_samples
    6
    >>> ids(torch.tensor([0, 0, 1]), scene_indices=torch.tensor([2, 0])).tolist()
    [4, 5, 0]
    """

    offsets: Tensor

    def __init__(self, agent_counts: Tensor | Sequence[int]) -> None:
        super().__init__()
        counts = torch.as_tensor(agent_counts)
        if counts.numel() == 0:  # an empty list is a float tensor: say what is wrong with it
            raise ValueError("agent_counts must count the agents of at least one scene, got none")
        check_labels("agent_counts", counts, None)
        if bool((counts < 0).any()):
            raise ValueError("agent_counts must be >= 0")
        offsets = torch.zeros(counts.numel() + 1, dtype=torch.long)
        offsets[1:] = counts.long().cumsum(0)
        if int(offsets[-1]) < 1:
            raise ValueError("agent_counts must count at least one agent")
        self.register_buffer("offsets", offsets)

    @property
    def num_samples(self) -> int:
        """Rows of the bank: every agent of every scene."""
        return int(self.offsets[-1])

    @property
    def num_scenes(self) -> int:
        return self.offsets.numel() - 1

    def forward(self, batch: Tensor, scene_indices: Tensor, valid: Tensor | None = None) -> Tensor:
        """``(N,)`` int64 ids (arguments as `agent_indices`, without ``max_agents``); ``-1``
        for invalid agents."""
        position, mask = _positions(batch, scene_indices, valid)
        scenes = scene_indices.to(batch.device)
        if scenes.numel() and (int(scenes.min()) < 0 or int(scenes.max()) >= self.num_scenes):
            raise ValueError(f"scene_indices must lie in [0, {self.num_scenes}), the scenes mapped")
        offsets = self.offsets.to(batch.device)
        start, count = offsets[scenes][batch], (offsets[1:] - offsets[:-1])[scenes][batch]
        if bool((mask & (position >= count)).any()):
            raise ValueError("a scene has more valid agents than its agent_counts entry")
        return torch.where(mask, start + position, torch.full_like(position, -1))

    def extra_repr(self) -> str:
        return f"num_scenes={self.num_scenes}, num_samples={self.num_samples}"
