"""The reference predictor's layers: the agent encoder and the scene interactor (steps 1 and 3
of the pipeline in `model`)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["AgentEncoder", "SceneInteractor", "last_valid", "mlp"]


def mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    """Linear → ReLU → Linear."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, out))


def last_valid(points: Tensor, valid: Tensor) -> Tensor:
    """``(..., T, 2)`` → ``(..., 2)``: the position at the last valid step (0 if none)."""
    steps = torch.arange(valid.shape[-1], device=valid.device)
    index = torch.where(valid, steps, -1).amax(dim=-1)  # (...,), -1 when nothing is valid
    picked = points.gather(-2, index.clamp(min=0)[..., None, None].expand(*index.shape, 1, 2))
    return picked.squeeze(-2) * (index >= 0).unsqueeze(-1).to(points.dtype)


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
        layer = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=4 * dim, dropout=dropout, batch_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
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
        ignore = ~valid & any_valid.unsqueeze(1)
        x = self.transformer(x, src_key_padding_mask=ignore)
        _, hidden = self.gru(x * validf)
        return hidden[-1] * any_valid.unsqueeze(-1).to(x.dtype)


class SceneInteractor(nn.Module):
    r"""$F_{context} = \mathrm{MHA}(H_{mode}, [F_a, F_m] + F_p, [F_a, F_m] + F_p)$.

    $H_{mode} = Q + \phi(F_{target})$ with $K$ learned queries $Q \in \mathbb{R}^{K \times D}$,
    $F_p = \mathrm{MLP}(x, y)$ of each token's current position in the agent frame (for an
    agent, its last valid observed position). The attention is followed by a residual,
    LayerNorm and a feed-forward block. The keys carry no index information, so the result
    is invariant to the order of the neighbours and lanes.
    """

    def __init__(self, dim: int, modes: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.empty(modes, dim))
        nn.init.normal_(self.queries, std=1.0)
        self.query_proj = mlp(dim, dim, dim)
        self.position = mlp(2, dim, dim)
        self.attention = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = mlp(dim, 4 * dim, dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, target: Tensor, tokens: Tensor, positions: Tensor, valid: Tensor) -> Tensor:
        """``target (N, D)``, ``tokens (N, S, D)``, ``positions (N, S, 2)``, ``valid (N, S)``
        bool (token 0, the target, must be valid) → ``(N, K, D)``."""
        queries = self.queries.unsqueeze(0) + self.query_proj(target).unsqueeze(1)
        keys = tokens + self.position(positions)
        attended, _ = self.attention(
            queries, keys, keys, key_padding_mask=~valid, need_weights=False
        )
        context = self.norm1(queries + attended)
        return self.norm2(context + self.ffn(context))
