r"""The lane encoder of the SAIL predictor (SAIL §3.5.1): $F_m$, each lane node once.

`LaneGraphEncoder` runs ``gat_layers`` graph attention layers over the lane nodes of a batch
(`data.scenes.LaneBatch`), each node once however many targets it lies beside. A node has no
feature of its own frame: what it learns of its lane comes from its neighbours' poses in its
own frame (position and direction, $(x, y, \cos, \sin)$), so the tokens are invariant to
rotations and translations of the map. Each target then reads a node through the node's
pose in the target's frame (`layers.SceneInteractor`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from ..data.scenes import LaneBatch
from .layers import mlp

__all__ = ["LaneGraphEncoder"]

_SELF_POSE = (0.0, 0.0, 1.0, 0.0)  # a node in its own frame


class _GATLayer(nn.Module):
    r"""One multi-head graph attention layer (Veličković et al.) over an edge list, with the
    sender's pose in the receiver's frame added to its message, a residual and LayerNorm:

    $$
    m_{ji} = W h_j + \phi(\text{pose}_{j \to i}), \quad
    \alpha_{ji} = \mathrm{softmax}_{j \in \mathcal N(i)}
        \mathrm{LeakyReLU}(a_{dst}^\top W h_i + a_{src}^\top m_{ji}), \quad
    h_i' = \mathrm{LN}\big(h_i + W_o\, \mathrm{ELU}(\textstyle\sum_j \alpha_{ji} m_{ji})\big).
    $$
    """

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, dim // heads
        self.proj = nn.Linear(dim, dim, bias=False)
        self.pose = mlp(4, dim, dim)
        self.att_src = nn.Parameter(torch.empty(heads, self.head_dim))
        self.att_dst = nn.Parameter(torch.empty(heads, self.head_dim))
        nn.init.xavier_uniform_(self.att_src)
        nn.init.xavier_uniform_(self.att_dst)
        self.out = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, senders: Tensor, receivers: Tensor, pose: Tensor) -> Tensor:
        """``x (V, D)``, ``senders``/``receivers (E,)`` (every node receives at least one
        edge), ``pose (E, 4)`` → ``(V, D)``."""
        nodes, dim = x.shape
        h = self.proj(x).view(nodes, self.heads, self.head_dim)
        message = h[senders] + self.pose(pose).view(-1, self.heads, self.head_dim)  # (E, H, d)
        score = (h[receivers] * self.att_dst).sum(-1) + (message * self.att_src).sum(-1)
        score = F.leaky_relu(score, 0.2)  # (E, H)
        # a softmax over each receiver's incoming edges
        index = receivers.unsqueeze(1).expand(-1, self.heads)
        peak = score.new_full((nodes, self.heads), float("-inf"))
        peak = peak.scatter_reduce(0, index, score.detach(), reduce="amax")
        weight = (score - peak[receivers]).exp()
        total = weight.new_zeros(nodes, self.heads).index_add(0, receivers, weight)
        weight = self.dropout(weight / total[receivers])
        gathered = message.new_zeros(nodes, self.heads, self.head_dim)
        gathered = gathered.index_add(0, receivers, weight.unsqueeze(-1) * message)
        return self.norm(x + self.out(F.elu(gathered.reshape(nodes, dim))))


class LaneGraphEncoder(nn.Module):
    """A learned node embedding followed by ``layers`` graph attention layers along the lane
    edges plus self loops → ``(V, D)`` node tokens."""

    def __init__(self, dim: int, layers: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.node = nn.Parameter(torch.empty(dim))
        nn.init.normal_(self.node, std=1.0)
        self.layers = nn.ModuleList(_GATLayer(dim, heads, dropout) for _ in range(layers))

    def forward(self, lanes: LaneBatch) -> Tensor:
        nodes = lanes.nodes
        device = self.node.device
        loops = torch.arange(nodes, device=device)
        senders = torch.cat([lanes.edges[0], loops])
        receivers = torch.cat([lanes.edges[1], loops])
        own = torch.tensor(_SELF_POSE, dtype=lanes.edge_pose.dtype, device=device)
        pose = torch.cat([lanes.edge_pose, own.expand(nodes, 4)])
        x = self.node.expand(nodes, -1)
        for layer in self.layers:
            x = layer(x, senders, receivers, pose)
        return x
