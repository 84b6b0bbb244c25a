"""The reference predictor's layers: the agent encoder and the scene interactor (steps 1 and 3
of the pipeline in `model`)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from longtail_contrast.attributes import last_valid_step

from ..data.scenes import point_at

__all__ = [
    "AgentEncoder",
    "Attention",
    "SceneInteractor",
    "SelfAttentionLayer",
    "last_valid",
    "mlp",
    "shared_input_gru",
]


def mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    """Linear → ReLU → Linear."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, out))


def shared_input_gru(gru: nn.GRU, inputs: Tensor, h0: Tensor) -> Tensor:
    r"""``gru`` (one layer, ``batch_first``) over ``B`` sequences that share their inputs.

    The same recurrence as ``gru(inputs.expand(B, T, D), h0)``,
    $r_t = \sigma(W_{ir} x_t + b_{ir} + W_{hr} h_{t-1} + b_{hr})$,
    $u_t = \sigma(W_{iz} x_t + b_{iz} + W_{hz} h_{t-1} + b_{hz})$,
    $n_t = \tanh(W_{in} x_t + b_{in} + r_t \odot (W_{hn} h_{t-1} + b_{hn}))$,
    $h_t = (1 - u_t) \odot n_t + u_t \odot h_{t-1}$, with the input gates $W_i x_t + b_i$
    computed once for all ``B`` sequences instead of once per sequence: the SAIL decoder's
    inputs are the step queries $z_t$, the same for every target and mode.

    ``inputs (T, D_in)``, ``h0 (B, D)`` → ``(B, T, D)`` the hidden states.
    """
    gates = F.linear(inputs, gru.weight_ih_l0, gru.bias_ih_l0)  # (T, 3 D), shared
    reset_in, update_in, new_in = gates.chunk(3, dim=-1)
    hidden, states = h0, []
    for t in range(inputs.shape[0]):
        reset_h, update_h, new_h = F.linear(hidden, gru.weight_hh_l0, gru.bias_hh_l0).chunk(3, -1)
        reset = torch.sigmoid(reset_in[t] + reset_h)
        update = torch.sigmoid(update_in[t] + update_h)
        new = torch.tanh(new_in[t] + reset * new_h)
        hidden = new + update * (hidden - new)
        states.append(hidden)
    return torch.stack(states, dim=1)


def last_valid(points: Tensor, valid: Tensor) -> Tensor:
    """``(..., T, 2)`` → ``(..., 2)``: the position at the last valid step (0 if none)."""
    index = last_valid_step(valid)
    return point_at(points, index) * (index >= 0).unsqueeze(-1).to(points.dtype)


class Attention(nn.Module):
    """Multi-head attention (`nn.MultiheadAttention`'s arithmetic and initialisation) in few
    operations: a query and a fused key/value projection, `F.scaled_dot_product_attention`
    and an output projection. At the predictor's sizes (8 steps or 17 tokens, D = 32) the
    generality of `nn.MultiheadAttention` costs more than its arithmetic."""

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        # as nn.MultiheadAttention: Xavier over the joint (3 D, D) input projection, no biases
        bound = math.sqrt(6.0 / (3 * dim + dim))
        for projection in (self.query, self.key_value):
            nn.init.uniform_(projection.weight, -bound, bound)
            nn.init.zeros_(projection.bias)
        nn.init.zeros_(self.out.bias)

    def forward(self, queries: Tensor, keys: Tensor, attend: Tensor) -> Tensor:
        """``queries (B, Q, D)``, ``keys (B, S, D)``, ``attend (B, 1, 1, S)`` bool (True = a
        key to attend to; every row needs one) → ``(B, Q, D)``."""
        b, length, d = queries.shape
        heads, width = self.heads, d // self.heads
        q = self.query(queries).view(b, length, heads, width).transpose(1, 2)
        k, v = self.key_value(keys).view(b, -1, 2, heads, width).permute(2, 0, 3, 1, 4)
        dropout = self.dropout if self.training else 0.0
        attended = F.scaled_dot_product_attention(q, k, v, attn_mask=attend, dropout_p=dropout)
        return self.out(attended.transpose(1, 2).reshape(b, length, d))


class SelfAttentionLayer(nn.Module):
    """A post-norm Transformer encoder layer (as `nn.TransformerEncoderLayer`: ReLU, a 4 D
    feed-forward block, dropout after the attention and the feed-forward) over `Attention`."""

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.dropout = dropout
        self.attention = Attention(dim, heads, dropout)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(
            nn.Linear(dim, 4 * dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(4 * dim, dim)
        )
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: Tensor, attend: Tensor) -> Tensor:
        """``x (B, T, D)``, ``attend (B, 1, 1, T)`` bool (see `Attention`) → ``(B, T, D)``."""
        x = self.norm1(x + F.dropout(self.attention(x, x, attend), self.dropout, self.training))
        return self.norm2(x + F.dropout(self.ffn(x), self.dropout, self.training))


class AgentEncoder(nn.Module):
    r"""Embedding → Transformer encoder → GRU over one agent's observed track.

    Per step $t$ the input is $[p_t, p_t - p_{t-1}, v_t]$ (position, displacement to the
    previous step, valid flag); the displacement is 0 unless both steps are valid and
    invalid steps have zero position. Invalid steps are masked out of the self-attention and
    zeroed before the GRU. An agent with no valid step gets a zero embedding (never NaN).

    Parameters
    ----------
    dim, steps, layers, heads, dropout
        Width $D$, number of observed steps, Transformer layers, attention heads, dropout.
    """

    def __init__(self, dim: int, steps: int, layers: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.steps = steps
        self.embed = nn.Linear(5, dim)
        self.time = nn.Parameter(torch.empty(steps, dim))
        nn.init.trunc_normal_(self.time, std=0.02)
        self.transformer = nn.ModuleList(
            SelfAttentionLayer(dim, heads, dropout) for _ in range(layers)
        )
        self.gru = nn.GRU(dim, dim, batch_first=True)

    def forward(self, track: Tensor, valid: Tensor) -> Tensor:
        """``track (B, T, 2)``, ``valid (B, T)`` bool → ``(B, D)``."""
        validf = valid.to(track.dtype).unsqueeze(-1)
        position = track * validf
        both = torch.zeros_like(validf)
        both[:, 1:] = validf[:, 1:] * validf[:, :-1]
        step = torch.zeros_like(position)
        step[:, 1:] = position[:, 1:] - position[:, :-1]
        x = self.embed(torch.cat([position, step * both, validf], dim=-1)) + self.time
        any_valid = valid.any(dim=1)
        # an all-invalid row would have every key masked (NaN): let it attend to everything
        attend = (valid | ~any_valid.unsqueeze(1))[:, None, None, :]
        for layer in self.transformer:
            x = layer(x, attend)
        _, hidden = self.gru(x * validf)
        return hidden[-1] * any_valid.unsqueeze(-1).to(x.dtype)


class SceneInteractor(nn.Module):
    r"""$F_{context} = \mathrm{MHA}(H_{mode}, [F_a, F_m] + F_p, [F_a, F_m] + F_p)$.

    $H_{mode} = Q + \phi(F_{target})$ with $K$ learned queries $Q \in \mathbb{R}^{K \times D}$,
    $F_p = \mathrm{MLP}(x, y, \cos, \sin, \Delta x, \Delta y)$ of each token's pose in the
    target's frame: its position (for an agent, its last valid observed position), its heading
    (an agent's own frame, a lane node's direction) and its last step (zero for a lane node),
    since each token was encoded in its own frame. The
    attention is followed by a residual, LayerNorm and a feed-forward block. The keys carry
    no index information, so the result is invariant to the order of the neighbours and
    lanes.
    """

    def __init__(self, dim: int, modes: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.empty(modes, dim))
        nn.init.normal_(self.queries, std=1.0)
        self.query_proj = mlp(dim, dim, dim)
        self.pose = mlp(6, dim, dim)
        self.attention = Attention(dim, heads, dropout)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = mlp(dim, 4 * dim, dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, target: Tensor, tokens: Tensor, pose: Tensor, valid: Tensor) -> Tensor:
        """``target (N, D)``, ``tokens (N, S, D)``, ``pose (N, S, 6)``, ``valid (N, S)`` bool
        (token 0, the target, must be valid) → ``(N, K, D)``."""
        queries = self.queries.unsqueeze(0) + self.query_proj(target).unsqueeze(1)
        keys = tokens + self.pose(pose)
        attended = self.attention(queries, keys, valid[:, None, None, :])
        context = self.norm1(queries + attended)
        return self.norm2(context + self.ffn(context))
