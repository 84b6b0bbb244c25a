r"""The reference SAIL trajectory predictor (SAIL §3.5 and §3.9).

The input is flat, as HiVT and QCNet are fed (`data.scenes.SceneBatch`): the distinct agents
of a batch of scenes, each once in its own frame, the targets among them and, for each
target, the agents and lane nodes it attends to with their poses in the target's frame.
Every output is in each target's frame (origin at its current position, heading along +x).

1. `AgentEncoder`, once per agent: per-step features ``[x, y, dx, dy, valid]`` in the agent's
   own frame → linear embedding + learned time embedding → Transformer encoder
   (``encoder_layers``) → GRU → last hidden state, $F_a = \{F_{target}, F_{neighbors}\}$.
2. `LaneGraphEncoder` (optional; ETH/UCY has no map), once per lane node: a
   ``gat_layers``-layer graph attention network along the lanes, $F_m$.
3. `SceneInteractor`, per target: $K$ modal queries $H_{mode}$ (learned queries plus a
   projection of $F_{target}$) attend over $[F_a, F_m] + F_p$ with ``heads``-head attention,
   where $F_p$ is an MLP of each token's pose in the target's frame (position, heading and,
   for an agent, its last step: invariant to rotations and translations of the scene) →
   $F_{context}$ ``(N, K, D)``.
4. `longtail_contrast.AttributeHeads` → $F_{fused}$ (or $F_{fused} = F_{context}$).
5. GRU decoder: $h_0 = F_{fused, k}$, inputs the learnable step queries $z_t$,
   $h_t = \mathrm{GRU}(h_{t-1}, z_t)$; $\phi_{MLP}(h_t, h_0)$ → Laplace location and scale per
   step, the paper's $(c^k_t, s^k_t) = \phi_{MLP}(h_t, h_0)$.
6. `scorer.ModeScorer` → the mode logit $\pi^k$ from the mode's whole track (history and
   $c^k$), $F_{target}$ and $F_{fused,k}$, all detached. The paper reads $\pi^k$ from
   $(h_t, h_0)$ too; that head does not learn which mode is right (see `scorer`).

A second view of the targets (the augmenter changes only their histories) reuses the agent and
lane tokens of the first pass (`SAILPredictor.embed` with ``context``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from longtail_contrast import AttributeHeads
from longtail_contrast.checks import check_features, check_positions, check_valid, describe

from ..data.scenes import LaneBatch, SceneBatch
from ..flags import option
from .lanes import LaneGraphEncoder
from .layers import AgentEncoder, SceneInteractor, last_valid, mlp, shared_input_gru
from .scorer import ModeInputs, ModeScorer

__all__ = [
    "AgentEncoder",
    "LaneGraphEncoder",
    "SAILConfig",
    "SAILOutput",
    "SAILPredictor",
    "SceneContext",
    "SceneInteractor",
]

_SCALE_FLOOR = 1e-3


@dataclass(frozen=True)
class SAILConfig:
    """Hyper-parameters of `SAILPredictor`; the defaults are the paper's for ETH/UCY.

    ``num_modes`` is 20 for ETH/UCY and 25 for nuScenes.
    """

    dim: int = option(32, "the embedding width D")
    num_modes: int = 20
    history_steps: int = 8
    future_steps: int = 12
    encoder_layers: int = 3
    gat_layers: int = 2
    heads: int = 4
    dropout: float = 0.0
    use_attribute_heads: bool = True

    def __post_init__(self) -> None:
        for name in (
            "dim",
            "num_modes",
            "history_steps",
            "future_steps",
            "encoder_layers",
            "gat_layers",
            "heads",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.history_steps < 2:
            raise ValueError(f"history_steps must be >= 2, got {self.history_steps}")
        if self.dim % self.heads != 0:
            raise ValueError(f"heads must divide dim, got dim={self.dim}, heads={self.heads}")
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")


class SceneContext(NamedTuple):
    """The interactor's tokens of a target's surroundings (its neighbours, then the lane
    nodes): they do not depend on the target's own history, so a second view of the same
    targets (the augmenter changes only the history) reuses them (`SAILPredictor.embed`).

    Attributes
    ----------
    tokens : Tensor
        ``(N, S, D)`` features $F_{neighbors}$ and $F_m$.
    pose : Tensor
        ``(N, S, 6)`` their poses in the target's frame (for $F_p$): position, heading and
        last step.
    valid : Tensor
        ``(N, S)`` bool.
    """

    tokens: Tensor
    pose: Tensor
    valid: Tensor


class SAILOutput(NamedTuple):
    """What `SAILPredictor` returns.

    Attributes
    ----------
    loc : Tensor
        ``(N, K, T_f, 2)`` Laplace locations $c_t^k$ (the predicted positions).
    scale : Tensor
        ``(N, K, T_f, 2)`` Laplace scales $s_t^k > 0$.
    logits : Tensor
        ``(N, K)`` mode logits; ``softmax`` gives $\\pi^k$.
    embedding : Tensor
        ``(N, D)`` the target's scene embedding for the contrastive losses: the mean over the
        $K$ modes of $F_{fused}$ (attribute-aware and scene-aware).
    attribute_values : Tensor or None
        ``(N, 3)`` predicted attributes $(\\hat y_e, \\hat y_r, \\hat y_s)$ for
        `longtail_contrast.attribute_loss`; ``None`` without attribute heads.
    context : SceneContext or None
        The tokens of the surroundings, for `SAILPredictor.embed` of a second view (``None``
        in an output built by hand: the losses do not read it).
    """

    loc: Tensor
    scale: Tensor
    logits: Tensor
    embedding: Tensor
    attribute_values: Tensor | None
    context: SceneContext | None = None


class SAILPredictor(nn.Module):
    """The SAIL trajectory predictor; see the module docstring for the pipeline.

    A neighbour is a token when it was observed at *any* step (not only the current one): a
    pedestrian seen a moment ago is still relevant, and its pose is that of its last observed
    position. The target token is always valid.

    The decoder predicts per-step displacements whose cumulative sum (from the origin, the
    target's current position) is the Laplace location.

    Examples
    --------
    >>> from examples.sail.data.scenes import SceneBatch
    >>> model = SAILPredictor(SAILConfig(num_modes=6))
    >>> agents = torch.randn(5, 8, 2)  # five agents, each in its own frame
    >>> batch = SceneBatch(
    ...     agents, torch.ones(5, 8, dtype=torch.bool), torch.tensor([0, 1]),
    ...     torch.tensor([[1, 2, 3], [0, 4, -1]]), torch.randn(2, 3, 6),
    ... )
    >>> out = model(batch)
    >>> out.loc.shape, out.logits.shape
    (torch.Size([2, 6, 12, 2]), torch.Size([2, 6]))
    """

    def __init__(self, config: SAILConfig | None = None) -> None:
        super().__init__()
        self.config = config = SAILConfig() if config is None else config
        d = config.dim
        self.encoder = AgentEncoder(
            d, config.history_steps, config.encoder_layers, config.heads, config.dropout
        )
        self.lane_encoder = LaneGraphEncoder(d, config.gat_layers, config.heads, config.dropout)
        self.interactor = SceneInteractor(d, config.num_modes, config.heads, config.dropout)
        self.attribute_heads = (
            AttributeHeads(d, num_heads=config.heads, dropout=config.dropout)
            if config.use_attribute_heads
            else None
        )
        self.step_queries = nn.Parameter(torch.empty(config.future_steps, d))  # z_t
        nn.init.trunc_normal_(self.step_queries, std=0.02)
        self.decoder = nn.GRU(d, d, batch_first=True)
        self.output_head = mlp(2 * d, 2 * d, 4)  # phi_MLP(h_t, h_0) -> (dc, s)
        self.mode_scorer = ModeScorer(d, config.history_steps, config.future_steps)  # pi

    def forward(self, batch: SceneBatch) -> SAILOutput:
        """Predict ``K`` futures per target of ``batch`` (a `data.scenes.SceneBatch`)."""
        target, fused, values, observed, context = self._encode(batch)
        loc, scale = self._decode(fused)
        inputs = ModeInputs(target, fused, observed, loc)  # ModeScorer detaches them
        logits = self.mode_scorer(inputs)
        return SAILOutput(loc, scale, logits, fused.mean(dim=1), values, context)

    def embed(
        self,
        batch: SceneBatch,
        history: Tensor | None = None,
        history_valid: Tensor | None = None,
        *,
        context: SceneContext | None = None,
    ) -> Tensor:
        """``(N, D)``: `forward`'s ``embedding`` alone, without decoding the modes (the
        contrastive views need nothing else, and the decoder, ``N K`` sequences, is a large
        part of a forward pass).

        ``history`` ``(N, T_h, 2)`` and ``history_valid`` ``(N, T_h)`` (``None``: all valid)
        replace the targets' own tracks (a second view), while every other agent keeps its
        track. With ``context`` (`SAILOutput.context` of a pass over the same batch), only
        ``history`` is encoded and the surroundings' tokens are reused: the same value as
        without it, for a fraction of the encoder's work.
        """
        return self._encode(batch, history, history_valid, context=context)[1].mean(dim=1)

    @torch.no_grad()
    def mode_inputs(self, batch: SceneBatch) -> ModeInputs:
        """What `mode_scorer` reads for ``batch``, without gradients:
        ``mode_scorer(model.mode_inputs(batch))`` equals ``model(batch).logits``."""
        target, fused, _, observed, _ = self._encode(batch)
        return ModeInputs(target, fused, observed, self._decode(fused)[0])

    def _encode(
        self,
        batch: SceneBatch,
        history: Tensor | None = None,
        history_valid: Tensor | None = None,
        *,
        context: SceneContext | None = None,
    ) -> tuple[Tensor, Tensor, Tensor | None, Tensor, SceneContext]:
        """$F_{target}$ ``(N, D)``, $F_{fused}$ ``(N, K, D)``, the attribute values, the
        observed history (zero where invalid) and the surroundings' tokens (``context``, when
        given, instead of encoding the agents and lanes)."""
        self._check(batch)
        n, agents = batch.targets.shape[0], batch.agents.shape[0]
        if history is None:
            if context is not None:
                raise ValueError("context is reused for a second view: pass its history too")
            history, history_valid = batch.history, batch.history_valid
            view = False
        else:
            history, history_valid = self._check_view(history, history_valid, n)
            view = True
        if context is None:
            if view:  # the original agents and the targets' views in one encoder pass
                encoded = self.encoder(
                    torch.cat([batch.agents, history]),
                    torch.cat([batch.agents_valid, history_valid]),
                )
                tokens, target = encoded[:agents], encoded[agents:]
            else:
                tokens = self.encoder(batch.agents, batch.agents_valid)  # each agent once
                target = tokens[batch.targets]
            context = self._context(batch, tokens)
        else:
            if not isinstance(context, SceneContext) or context.tokens.shape[0] != n:
                raise ValueError(f"context must be the SceneContext of these {n} targets")
            target = self.encoder(history, history_valid)
        always = torch.ones(n, 1, dtype=torch.bool, device=history.device)  # the target token
        context_out = self.interactor(
            target,
            torch.cat([target.unsqueeze(1), context.tokens], 1),
            torch.cat([_own_pose(history, history_valid).unsqueeze(1), context.pose], 1),
            torch.cat([always, context.valid], 1),
        )  # F_context (N, K, D)

        if self.attribute_heads is not None:
            attributes = self.attribute_heads(context_out)
            fused, values = attributes.fused, attributes.values
        else:
            fused, values = context_out, None

        observed = history * history_valid.unsqueeze(-1).to(history.dtype)
        return target, fused, values, observed, context

    def _context(self, batch: SceneBatch, agent_tokens: Tensor) -> SceneContext:
        """Each target's neighbour tokens and, with a map, its lane tokens, gathered from the
        tokens encoded once per agent and node."""
        neighbours = batch.neighbours
        tokens = [agent_tokens[neighbours.clamp(min=0)]]
        pose, valid = [batch.pose], [neighbours >= 0]
        lanes = batch.lanes
        if lanes is not None and lanes.tokens.shape[1] > 0:
            node_tokens = self.lane_encoder(lanes)
            tokens.append(node_tokens[lanes.tokens.clamp(min=0)])
            pose.append(F.pad(lanes.pose, (0, 2)))  # a lane node does not move: step (0, 0)
            valid.append(lanes.tokens >= 0)
        return SceneContext(torch.cat(tokens, 1), torch.cat(pose, 1), torch.cat(valid, 1))

    def _decode(self, fused: Tensor) -> tuple[Tensor, Tensor]:
        """$F_{fused}$ ``(N, K, D)`` → Laplace ``loc`` and ``scale``, ``(N, K, T_f, 2)`` each."""
        cfg = self.config
        n = fused.shape[0]
        k, t, d = cfg.num_modes, cfg.future_steps, cfg.dim
        h0 = fused.reshape(n * k, d)
        h = shared_input_gru(self.decoder, self.step_queries, h0)  # (N*K, T, D)
        # phi_MLP(h_t, h_0): its first layer's h_0 half is the same at every step
        first, activation, last = self.output_head
        hidden = (
            F.linear(h, first.weight[:, :d])
            + F.linear(h0, first.weight[:, d:], first.bias)[:, None]
        )
        params = last(activation(hidden))
        loc = params[..., :2].cumsum(dim=1).view(n, k, t, 2)
        scale = (F.softplus(params[..., 2:]) + _SCALE_FLOOR).view(n, k, t, 2)
        return loc, scale

    @torch.no_grad()
    def predict(self, batch: SceneBatch) -> tuple[Tensor, Tensor]:
        """Inference: ``(positions (N, K, T_f, 2), probs (N, K))`` without gradients.

        Call ``model.eval()`` first for deterministic results when ``dropout > 0``. Only the
        prediction path runs (no augmenter or contrastive branches; the attribute value heads
        are a negligible by-product of `AttributeHeads`).
        """
        out = self(batch)
        return out.loc, torch.softmax(out.logits.float(), dim=-1).to(out.loc.dtype)

    def _check(self, batch: SceneBatch) -> None:
        """The library's checks (`longtail_contrast.checks`) on every part of ``batch``."""
        if not isinstance(batch, SceneBatch):
            raise TypeError(f"batch must be a SceneBatch, got {type(batch).__name__}")
        steps = self.config.history_steps
        agents = batch.agents
        check_positions("batch.agents", agents, f"(U, {steps}, 2)", 3)
        if agents.shape[1] != steps:
            raise ValueError(f"batch.agents must be (U, {steps}, 2), got {tuple(agents.shape)}")
        check_valid(
            "batch.agents_valid", batch.agents_valid, tuple(agents.shape[:2]), agents.device
        )
        n = _check_index("batch.targets", batch.targets, 1, agents.shape[0], 0)
        width = _check_index("batch.neighbours", batch.neighbours, 2, agents.shape[0], -1, n)
        check_features("batch.pose", batch.pose, f"({n}, {width}, 6)", 3)
        if tuple(batch.pose.shape) != (n, width, 6):
            raise ValueError(f"batch.pose must be ({n}, {width}, 6), got {describe(batch.pose)}")
        if batch.lanes is not None:
            self._check_lanes(batch.lanes, n)

    @staticmethod
    def _check_lanes(lanes: LaneBatch, n: int) -> None:
        if not isinstance(lanes, LaneBatch):
            raise TypeError(f"batch.lanes must be a LaneBatch or None, got {type(lanes).__name__}")
        nodes = lanes.nodes
        if isinstance(nodes, bool) or not isinstance(nodes, int) or nodes < 0:
            raise ValueError(f"batch.lanes.nodes must be an integer >= 0, got {nodes!r}")
        width = _check_index("batch.lanes.tokens", lanes.tokens, 2, nodes, -1, n)
        check_features("batch.lanes.pose", lanes.pose, f"({n}, {width}, 4)", 3)
        if tuple(lanes.pose.shape) != (n, width, 4):
            raise ValueError(
                f"batch.lanes.pose must be ({n}, {width}, 4), got {describe(lanes.pose)}"
            )
        edges = lanes.edges
        if edges.dim() != 2 or edges.shape[0] != 2:
            raise ValueError(f"batch.lanes.edges must be (2, E), got {describe(edges)}")
        _check_index("batch.lanes.edges", edges.reshape(-1), 1, nodes, 0)
        count = edges.shape[1]
        check_features("batch.lanes.edge_pose", lanes.edge_pose, f"({count}, 4)", 2)
        if tuple(lanes.edge_pose.shape) != (count, 4):
            raise ValueError(
                f"batch.lanes.edge_pose must be ({count}, 4), got {describe(lanes.edge_pose)}"
            )

    def _check_view(
        self, history: Tensor, history_valid: Tensor | None, n: int
    ) -> tuple[Tensor, Tensor]:
        steps = self.config.history_steps
        check_positions("history", history, f"({n}, {steps}, 2)", 3)
        if tuple(history.shape) != (n, steps, 2):
            raise ValueError(f"history must be ({n}, {steps}, 2), got {tuple(history.shape)}")
        return history, check_valid("history_valid", history_valid, (n, steps), history.device)


def _own_pose(history: Tensor, history_valid: Tensor) -> Tensor:
    """``(N, 6)`` a target's token pose in its own frame: its last valid observed position,
    heading ``(1, 0)`` and its last step (zero unless both of its ends are valid)."""
    n = history.shape[0]
    heading = torch.tensor([1.0, 0.0], dtype=history.dtype, device=history.device).expand(n, 2)
    both = (history_valid[:, -1] & history_valid[:, -2]).unsqueeze(-1)
    step = torch.where(both, history[:, -1] - history[:, -2], 0.0)
    return torch.cat([last_valid(history, history_valid), heading, step], dim=-1)


def _check_index(
    name: str, index: Tensor, ndim: int, size: int, lowest: int, rows: int | None = None
) -> int:
    """Raise unless ``index`` is an int64 tensor of rank ``ndim`` (``rows`` first, when given)
    whose entries lie in ``[lowest, size)``; returns its last dimension."""
    if not isinstance(index, Tensor) or index.dtype != torch.int64 or index.dim() != ndim:
        raise TypeError(f"{name} must be an int64 tensor of rank {ndim}, got {describe(index)}")
    if rows is not None and index.shape[0] != rows:
        raise ValueError(f"{name} must have {rows} rows (one per target), got {describe(index)}")
    if index.numel() and (int(index.min()) < lowest or int(index.max()) >= size):
        raise ValueError(
            f"{name} must lie in [{lowest}, {size}), got [{int(index.min())}, {int(index.max())}]"
        )
    return index.shape[-1]
