"""The lane graph of the SAIL predictor and its encoder (SAIL §3.5.1): $F_m$.

`LaneGraph` holds each target's lane nodes in its agent frame; `LaneGraphEncoder` embeds them
and runs ``gat_layers`` graph attention layers over their adjacency.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F

__all__ = ["LaneGraph", "LaneGraphEncoder"]


class LaneGraph(NamedTuple):
    """A lane graph per target, in its agent frame.

    Attributes
    ----------
    nodes : Tensor
        ``(N, L, lane_features)`` node features; ``nodes[..., :2]`` is the node's ``(x, y)``.
    adjacency : Tensor, optional
        ``(N, L, L)`` bool, True where node ``i`` may attend to node ``j`` (self loops are
        always added). ``None`` means a dense graph.
    valid : Tensor, optional
        ``(N, L)`` bool, True = real node (padding is False). ``None`` means all valid.
    """

    nodes: Tensor
    adjacency: Tensor | None = None
    valid: Tensor | None = None


class _GATLayer(nn.Module):
    """One multi-head graph attention layer (Veličković et al.) with a residual and LayerNorm."""

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, dim // heads
        self.proj = nn.Linear(dim, dim, bias=False)
        self.att_src = nn.Parameter(torch.empty(heads, self.head_dim))
        self.att_dst = nn.Parameter(torch.empty(heads, self.head_dim))
        nn.init.xavier_uniform_(self.att_src)
        nn.init.xavier_uniform_(self.att_dst)
        self.out = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, allowed: Tensor) -> Tensor:
        """``x (N, L, D)``, ``allowed (N, L, L)`` bool (every row has a True) → ``(N, L, D)``."""
        n, length, dim = x.shape
        # (N, H, L, d): heads first, so that the softmax and the aggregation run over the
        # innermost, contiguous axis
        h = self.proj(x).view(n, length, self.heads, self.head_dim).transpose(1, 2)
        dst = (h * self.att_dst.unsqueeze(1)).sum(-1)  # (N, H, L): node i as the receiver
        src = (h * self.att_src.unsqueeze(1)).sum(-1)  # (N, H, L): node j as the sender
        scores = F.leaky_relu(dst.unsqueeze(-1) + src.unsqueeze(-2), 0.2)  # (N, H, L_i, L_j)
        scores = scores.masked_fill(~allowed.unsqueeze(1), float("-inf"))
        weights = self.dropout(torch.softmax(scores, dim=-1))
        messages = (weights @ h).transpose(1, 2).reshape(n, length, dim)
        return self.norm(x + self.out(F.elu(messages)))


class LaneGraphEncoder(nn.Module):
    """Linear node embedding followed by ``layers`` graph attention layers → ``(N, L, D)``.

    Attention runs over ``adjacency`` (dense when ``None``) restricted to valid nodes, plus
    self loops; invalid (padding) nodes come out as zeros.
    """

    def __init__(self, features: int, dim: int, layers: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(features, dim), nn.ReLU(), nn.Linear(dim, dim))
        self.layers = nn.ModuleList(_GATLayer(dim, heads, dropout) for _ in range(layers))

    def forward(self, lanes: LaneGraph) -> Tensor:
        nodes = lanes.nodes
        n, length, _ = nodes.shape
        valid = (
            torch.ones(n, length, dtype=torch.bool, device=nodes.device)
            if lanes.valid is None
            else lanes.valid
        )
        allowed = valid.unsqueeze(1) & valid.unsqueeze(2)
        if lanes.adjacency is not None:
            allowed = allowed & lanes.adjacency
        allowed = allowed | torch.eye(length, dtype=torch.bool, device=nodes.device)
        x = self.embed(nodes)
        for layer in self.layers:
            x = layer(x, allowed)
        return x * valid.unsqueeze(-1).to(x.dtype)
