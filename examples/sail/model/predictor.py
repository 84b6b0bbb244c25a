r"""The reference SAIL trajectory predictor (SAIL §3.5 and §3.9).

Pipeline, all in the target's agent frame (origin at its current position, heading along +x):

1. `AgentEncoder` (shared by the target and its neighbours): per-step features
   ``[x, y, dx, dy, valid]`` → linear embedding + learned time embedding → Transformer encoder
   (``encoder_layers``) → GRU → last hidden state, $F_a = \{F_{target}, F_{neighbors}\}$.
2. `LaneGraphEncoder` (optional; ETH/UCY has no map): a ``gat_layers``-layer graph attention
   network over lane polyline nodes and their adjacency, $F_m$.
3. `SceneInteractor`: $K$ modal queries $H_{mode}$ (learned queries plus a projection of
   $F_{target}$) attend over $[F_a, F_m] + F_p$ with ``heads``-head attention, where $F_p$
   is an MLP of each token's current position → $F_{context}$ ``(N, K, D)``.
4. `longtail_contrast.AttributeHeads` → $F_{fused}$ (or $F_{fused} = F_{context}$).
5. GRU decoder: $h_0 = F_{fused, k}$, inputs the learnable step queries $z_t$,
   $h_t = \mathrm{GRU}(h_{t-1}, z_t)$; $\phi_{MLP}(h_t, h_0)$ → Laplace location and scale per
   step, the paper's $(c^k_t, s^k_t) = \phi_{MLP}(h_t, h_0)$.
6. `scorer.ModeScorer` → the mode logit $\pi^k$ from the mode's whole track (history and
   $c^k$), $F_{target}$ and $F_{fused,k}$, all detached. The paper reads $\pi^k$ from
   $(h_t, h_0)$ too; that head does not learn which mode is right (see `scorer`).

Only the observed part of the neighbour tracks (the first ``history_steps`` steps) is ever an
input; a longer ``neighbours`` tensor (e.g. ETH/UCY's whole 20-step window) is cut to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from longtail_contrast import AttributeHeads
from longtail_contrast.checks import check_positions, check_valid, describe

from .lanes import LaneGraph, LaneGraphEncoder
from .layers import AgentEncoder, SceneInteractor, last_valid, mlp
from .scorer import ModeInputs, ModeScorer

__all__ = [
    "AgentEncoder",
    "LaneGraph",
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

    ``num_modes`` is 20 for ETH/UCY and 25 for nuScenes. ``lane_features`` is the width of a
    lane node's features, whose first two entries must be its ``(x, y)`` in the agent frame.
    """

    dim: int = 32
    num_modes: int = 20
    history_steps: int = 8
    future_steps: int = 12
    encoder_layers: int = 3
    gat_layers: int = 2
    heads: int = 4
    dropout: float = 0.0
    use_attribute_heads: bool = True
    lane_features: int = 4

    def __post_init__(self) -> None:
        for name in (
            "dim",
            "num_modes",
            "history_steps",
            "future_steps",
            "encoder_layers",
            "gat_layers",
            "heads",
            "lane_features",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.history_steps < 2:
            raise ValueError(f"history_steps must be >= 2, got {self.history_steps}")
        if self.dim % self.heads != 0:
            raise ValueError(f"heads must divide dim, got dim={self.dim}, heads={self.heads}")
        if self.lane_features < 2:
            raise ValueError(f"lane_features must be >= 2 (x, y first), got {self.lane_features}")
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
    positions : Tensor
        ``(N, S, 2)`` their current positions in the target's frame (for $F_p$).
    valid : Tensor
        ``(N, S)`` bool.
    """

    tokens: Tensor
    positions: Tensor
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

    Neighbour tokens are valid when the neighbour is annotated at *any* observed step (not
    only the current one): a pedestrian seen a moment ago is still relevant, and its
    positional encoding uses its last observed position. The target token is always valid.

    The decoder predicts per-step displacements whose cumulative sum (from the origin, the
    target's current position) is the Laplace location.

    Examples
    --------
    >>> model = SAILPredictor(SAILConfig(num_modes=6))
    >>> out = model(torch.randn(4, 8, 2), None, torch.randn(4, 3, 8, 2), None)
    >>> out.loc.shape, out.logits.shape
    (torch.Size([4, 6, 12, 2]), torch.Size([4, 6]))
    """

    def __init__(self, config: SAILConfig | None = None) -> None:
        super().__init__()
        self.config = config = SAILConfig() if config is None else config
        d = config.dim
        self.encoder = AgentEncoder(
            d, config.history_steps, config.encoder_layers, config.heads, config.dropout
        )
        self.lane_encoder = LaneGraphEncoder(
            config.lane_features, d, config.gat_layers, config.heads, config.dropout
        )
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

    def forward(
        self,
        history: Tensor,
        history_valid: Tensor | None,
        neighbours: Tensor,
        neighbours_valid: Tensor | None,
        lanes: LaneGraph | None = None,
    ) -> SAILOutput:
        """Predict ``K`` futures per target.

        Parameters
        ----------
        history : Tensor
            ``(N, history_steps, 2)`` target positions in its agent frame.
        history_valid : Tensor or None
            ``(N, history_steps)`` bool; ``None`` = all valid.
        neighbours : Tensor
            ``(N, A, T, 2)`` neighbour positions in the target's frame, ``T >= history_steps``
            (``A`` may be 0); only the first ``history_steps`` steps are used.
        neighbours_valid : Tensor or None
            ``(N, A, T)`` bool; ``None`` = all valid.
        lanes : LaneGraph, optional
            The lane graph; ``None`` (ETH/UCY) contributes no tokens.
        """
        target, fused, values, observed, context = self._encode(
            history, history_valid, neighbours, neighbours_valid, lanes
        )
        loc, scale = self._decode(fused)
        inputs = ModeInputs(target, fused, observed, loc)  # ModeScorer detaches them
        logits = self.mode_scorer(inputs)
        return SAILOutput(loc, scale, logits, fused.mean(dim=1), values, context)

    def embed(
        self,
        history: Tensor,
        history_valid: Tensor | None,
        neighbours: Tensor,
        neighbours_valid: Tensor | None,
        lanes: LaneGraph | None = None,
        *,
        context: SceneContext | None = None,
    ) -> Tensor:
        """``(N, D)``: `forward`'s ``embedding`` alone (arguments as there), without decoding
        the modes. The contrastive views need nothing else, and the decoder (``N K``
        sequences) is a large part of a forward pass.

        With ``context`` (`SAILOutput.context` of a pass over the same targets, e.g. the
        original of an augmented history), only the target's history is encoded and the
        surroundings' tokens are reused (``neighbours`` and ``lanes`` are then not read):
        the same value as without it, for a fraction of the encoder's work.
        """
        fused = self._encode(
            history, history_valid, neighbours, neighbours_valid, lanes, context=context
        )[1]
        return fused.mean(dim=1)

    @torch.no_grad()
    def mode_inputs(
        self,
        history: Tensor,
        history_valid: Tensor | None,
        neighbours: Tensor,
        neighbours_valid: Tensor | None,
        lanes: LaneGraph | None = None,
    ) -> ModeInputs:
        """What `mode_scorer` reads for these inputs (arguments as in `forward`), without
        gradients: ``mode_scorer(model.mode_inputs(...))`` equals ``model(...).logits``."""
        target, fused, _, observed, _ = self._encode(
            history, history_valid, neighbours, neighbours_valid, lanes
        )
        return ModeInputs(target, fused, observed, self._decode(fused)[0])

    def _encode(
        self,
        history: Tensor,
        history_valid: Tensor | None,
        neighbours: Tensor,
        neighbours_valid: Tensor | None,
        lanes: LaneGraph | None,
        *,
        context: SceneContext | None = None,
    ) -> tuple[Tensor, Tensor, Tensor | None, Tensor, SceneContext]:
        """$F_{target}$ ``(N, D)``, $F_{fused}$ ``(N, K, D)``, the attribute values, the
        observed history (zero where invalid) and the surroundings' tokens (``context``, when
        given, instead of encoding the neighbours and lanes)."""
        cfg = self.config
        history, history_valid, neighbours, neighbours_valid = self._check(
            history, history_valid, neighbours, neighbours_valid
        )
        n = history.shape[0]
        if context is None:
            # one encoder pass over the targets and all their neighbours: F_a = {F_target, F_nbr}
            a = neighbours.shape[1]
            tracks = torch.cat([history.unsqueeze(1), neighbours], dim=1)
            tracks_valid = torch.cat([history_valid.unsqueeze(1), neighbours_valid], dim=1)
            agents = self.encoder(
                tracks.reshape(n * (a + 1), cfg.history_steps, 2),
                tracks_valid.reshape(n * (a + 1), cfg.history_steps),
            ).view(n, a + 1, -1)
            target, positions = agents[:, 0], last_valid(tracks, tracks_valid)
            tokens, positions = [agents[:, 1:]], [positions[:, 1:]]
            valid = [tracks_valid[:, 1:].any(dim=-1)]
            if lanes is not None and self._check_lanes(lanes, n).nodes.shape[1] > 0:
                lane_valid = lanes.valid
                if lane_valid is None:
                    lane_valid = torch.ones(
                        lanes.nodes.shape[:2], dtype=torch.bool, device=lanes.nodes.device
                    )
                tokens.append(self.lane_encoder(lanes))
                positions.append(lanes.nodes[..., :2])
                valid.append(lane_valid.to(history.device))
            context = SceneContext(
                torch.cat(tokens, 1), torch.cat(positions, 1), torch.cat(valid, 1)
            )
        else:
            if not isinstance(context, SceneContext) or context.tokens.shape[0] != n:
                raise ValueError(f"context must be the SceneContext of these {n} targets")
            target = self.encoder(history, history_valid)
        own = last_valid(history, history_valid).unsqueeze(1)
        always = torch.ones(n, 1, dtype=torch.bool, device=history.device)  # the target token
        context_out = self.interactor(
            target,
            torch.cat([target.unsqueeze(1), context.tokens], 1),
            torch.cat([own, context.positions], 1),
            torch.cat([always, context.valid], 1),
        )  # F_context (N, K, D)

        if self.attribute_heads is not None:
            attributes = self.attribute_heads(context_out)
            fused, values = attributes.fused, attributes.values
        else:
            fused, values = context_out, None

        observed = history * history_valid.unsqueeze(-1).to(history.dtype)
        return target, fused, values, observed, context

    def _decode(self, fused: Tensor) -> tuple[Tensor, Tensor]:
        """$F_{fused}$ ``(N, K, D)`` → Laplace ``loc`` and ``scale``, ``(N, K, T_f, 2)`` each."""
        cfg = self.config
        n = fused.shape[0]
        k, t, d = cfg.num_modes, cfg.future_steps, cfg.dim
        h0 = fused.reshape(n * k, d)
        z = self.step_queries.unsqueeze(0).expand(n * k, t, d)
        h, _ = self.decoder(z, h0.unsqueeze(0).contiguous())  # (N*K, T, D)
        params = self.output_head(torch.cat([h, h0.unsqueeze(1).expand(-1, t, -1)], dim=-1))
        loc = params[..., :2].cumsum(dim=1).view(n, k, t, 2)
        scale = (F.softplus(params[..., 2:]) + _SCALE_FLOOR).view(n, k, t, 2)
        return loc, scale

    @torch.no_grad()
    def predict(
        self,
        history: Tensor,
        history_valid: Tensor | None,
        neighbours: Tensor,
        neighbours_valid: Tensor | None,
        lanes: LaneGraph | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Inference: ``(positions (N, K, T_f, 2), probs (N, K))`` without gradients.

        Call ``model.eval()`` first for deterministic results when ``dropout > 0``. Only the
        prediction path runs (no augmenter or contrastive branches; the attribute value heads
        are a negligible by-product of `AttributeHeads`).
        """
        out = self(history, history_valid, neighbours, neighbours_valid, lanes)
        return out.loc, torch.softmax(out.logits.float(), dim=-1).to(out.loc.dtype)

    def _check(
        self,
        history: Tensor,
        history_valid: Tensor | None,
        neighbours: Tensor,
        neighbours_valid: Tensor | None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The library's checks (`longtail_contrast.checks`) on every input; the neighbours
        cut to the observed steps and zeroed where invalid."""
        steps = self.config.history_steps
        check_positions("history", history, f"(N, {steps}, 2)", 3)
        n = history.shape[0]
        if history.shape[1] != steps:
            raise ValueError(f"history must be (N, {steps}, 2), got {tuple(history.shape)}")
        history_valid = check_valid("history_valid", history_valid, (n, steps), history.device)
        check_positions("neighbours", neighbours, f"(N, A, T >= {steps}, 2)", 4)
        if neighbours.shape[0] != n or neighbours.shape[2] < steps:
            raise ValueError(
                f"neighbours must be (N, A, T >= {steps}, 2) with N = {n}, "
                f"got {tuple(neighbours.shape)}"
            )
        neighbours_valid = check_valid(
            "neighbours_valid", neighbours_valid, tuple(neighbours.shape[:3]), neighbours.device
        )[:, :, :steps]
        neighbours = neighbours[:, :, :steps] * neighbours_valid.unsqueeze(-1).to(history.dtype)
        return history, history_valid, neighbours, neighbours_valid

    def _check_lanes(self, lanes: LaneGraph, n: int) -> LaneGraph:
        if not isinstance(lanes, LaneGraph):
            raise TypeError(f"lanes must be a LaneGraph or None, got {type(lanes).__name__}")
        f = self.config.lane_features
        nodes = lanes.nodes
        if nodes.dim() != 3 or nodes.shape[0] != n or nodes.shape[2] != f:
            raise ValueError(f"lanes.nodes must be (N, L, {f}) with N = {n}, got {describe(nodes)}")
        length = nodes.shape[1]
        for name, mask, shape in (
            ("adjacency", lanes.adjacency, (n, length, length)),
            ("valid", lanes.valid, (n, length)),
        ):
            if mask is not None and (mask.dtype != torch.bool or mask.shape != shape):
                raise ValueError(f"lanes.{name} must be a bool {shape} tensor or None")
        return lanes
