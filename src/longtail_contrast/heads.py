r"""Attribute disentanglement, prediction and gated fusion (SAIL §3.5.2 and §3.9).

`AttributeHeads` sits between a scene interactor, which produces $K$ mode features
$F_{\text{context}}$ per agent, and the trajectory decoder, which consumes $F_{\text{fused}}$.
It extracts one feature per long-tail attribute (prediction error $e$, collision risk $r$,
state complexity $s$), predicts the attribute values from them, and adds their gated sum to
every mode. `attribute_loss` is the auxiliary supervision $L_{attr}$ on the predicted values.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from ._layers import mlp
from .checks import (
    REDUCTIONS,
    all_finite,
    check_choice,
    check_count,
    check_features,
    check_real,
    check_valid,
    compute_dtype,
    describe,
    reduce_loss,
)

__all__ = ["AttributeHeads", "AttributeOutput", "attribute_loss"]

_ATTRIBUTES = ("error", "risk", "complexity")  # y_e, y_r, y_s: the order of every "3" axis


class AttributeOutput(NamedTuple):
    r"""What `AttributeHeads` returns; the attribute axis is ordered $(e, r, s)$.

    Attributes
    ----------
    features : Tensor
        ``(N, 3, D)`` disentangled attribute features $F_e, F_r, F_s$.
    values : Tensor
        ``(N, 3)`` predicted attribute values $\hat y_e, \hat y_r, \hat y_s$ (the
        input of `attribute_loss`).
    gates : Tensor
        ``(N, 3)`` attribute gates $g_e, g_r, g_s \in (0, 1)$.
    fused : Tensor
        ``(N, K, D)`` $F_{\text{fused}} = F_{\text{context}} + F_{\text{gated}}$, for the
        decoder.
    """

    features: Tensor
    values: Tensor
    gates: Tensor
    fused: Tensor


class AttributeHeads(nn.Module):
    r"""Attribute feature extractor, attribute value heads and attribute gating.

    From the $K$ mode features $F_{\text{context}} \in \mathbb{R}^{K \times D}$ of an agent,
    with $F_{\text{scene}} = \frac{1}{K} \sum_k F_{\text{context}, k}$ and, for each attribute
    $a \in \{e, r, s\}$, a learned query $q_a \in \mathbb{R}^D$,

    $$
    F_a = \phi_{\text{MHA}_a}\big(q_a + F_{\text{scene}},\; F_{\text{context}},\;
          F_{\text{context}}\big), \qquad
    \hat y_a = \phi_{\text{MLP}_a}(F_a),
    $$

    $$
    g = [g_e, g_r, g_s]^\top = \sigma\big(\phi_g(F_{\text{scene}})\big), \qquad
    F_{\text{gated}} = \sum_{a} g_a F_a, \qquad
    F_{\text{fused}, k} = F_{\text{context}, k} + F_{\text{gated}} .
    $$

    Each $\phi_{\text{MHA}_a}$ is its own `torch.nn.MultiheadAttention` (one query token
    attending over the $K$ mode tokens); $\phi_{\text{MLP}_a}$ and $\phi_g$ are two-layer
    ReLU MLPs ($D \to$ ``hidden`` $\to 1$, resp. $\to 3$).

    Parameters
    ----------
    dim : int
        $D$, the width of the context features (the paper's is 32).
    num_heads : int
        Attention heads of each $\phi_{\text{MHA}_a}$; must divide ``dim``. 4 as in the
        paper's scene interactor.
    hidden : int, optional
        Hidden width of the value heads and of $\phi_g$; ``None`` means ``dim``.
    dropout : float
        Dropout on the attention weights (`torch.nn.MultiheadAttention`'s); 0 by default.

    Notes
    -----
    The paper writes $F_a = \phi_{\text{MHA}_a}(F_{\text{scene}})$, a self-attention over one
    token, which reduces to a linear map of $F_{\text{scene}}$. Here the scene feature plus a
    learned attribute query attends over the $K$ modes, so each attribute can weight the modes
    differently. With uniform attention, in particular with $K = 1$, this *is* the paper's
    form: $F_a = W_o (W_v F_{\text{scene}} + b_v) + b_o$. The module adds no positional
    information, so it is equivariant to a permutation of the modes.

    The value heads are only needed for `attribute_loss`; they cost
    $O(N D \cdot \text{hidden})$, negligible next to the $O(N K D^2)$ key/value projections.

    **Mixed precision.** The forward pass follows autocast like any layer: ``features``,
    ``values`` and ``gates`` come in the autocast dtype, ``fused`` in the promotion of that and
    ``context``'s dtype (`attribute_loss` is float32 regardless). Only $\phi_g$ runs in the
    parameters' dtype: its input $F_{\text{scene}}$ is a mean of the context, so float32 costs
    next to nothing there and spares its ReLU the rounding (below). Under bfloat16 autocast
    (unit roundoff $u = 2^{-8}$), against float32 on the same inputs (relative L2 error at
    ``N = 4096, K = 6, D = 128``): the outputs stay within $2u$ (``features`` 4e-3,
    ``values`` 5e-3, ``gates`` 2e-3, ``fused`` 8e-4), the gradients of the attention, the
    queries and $\phi_g$ within 7e-3 (a plain `torch.nn.MultiheadAttention`: 4e-3; $\phi_g$
    in bfloat16 was 4e-2). The gradient that `attribute_loss` sends back through the value
    heads drifts more, up to about $\sqrt u \approx$ 6e-2 (5e-2 on ``context``, 2e-2 on
    ``in_proj_weight``, 1e-2 on the heads' first layer): the rounding of $F_a$ flips about
    0.1 % of the heads' ReLUs, each switching a unit's gradient on or off, so the error grows
    like $\sqrt u$, not $u$. That is inherent to a ReLU fed bfloat16 (a plain
    MultiheadAttention followed by a ReLU MLP shows the same 5e-2, a smooth activation 6e-3);
    only a float32 attention, the bulk of the cost, would remove it.

    Examples
    --------
    >>> heads = AttributeHeads(dim=32)
    >>> context = torch.randn(8, 6, 32, requires_grad=True)  # (N, K, D) from the interactor
    >>> out = heads(context)
    >>> out.fused.shape, out.values.shape
    (torch.Size([8, 6, 32]), torch.Size([8, 3]))
    >>> attribute_loss(out.values, torch.rand(8, 3)).backward()
    """

    attributes: tuple[str, ...] = _ATTRIBUTES

    def __init__(
        self,
        dim: int,
        *,
        num_heads: int = 4,
        hidden: int | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.dim = check_count("dim", dim)
        self.num_heads = check_count("num_heads", num_heads)
        if self.dim % self.num_heads != 0:
            raise ValueError(f"num_heads must divide dim, got dim={dim}, num_heads={num_heads}")
        self.hidden = self.dim if hidden is None else check_count("hidden", hidden)
        self.dropout = check_real("dropout", dropout)
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")

        self.queries = nn.Parameter(torch.empty(len(_ATTRIBUTES), self.dim))  # q_e, q_r, q_s
        nn.init.trunc_normal_(self.queries, std=0.02)
        self.attention = nn.ModuleDict(
            {
                name: nn.MultiheadAttention(
                    self.dim, self.num_heads, dropout=self.dropout, batch_first=True
                )
                for name in _ATTRIBUTES
            }
        )
        self.value_heads = nn.ModuleDict(
            {name: mlp(self.dim, self.hidden, 1) for name in _ATTRIBUTES}
        )
        self.gate = mlp(self.dim, self.hidden, len(_ATTRIBUTES))  # phi_g

    def forward(self, context: Tensor, *, valid: Tensor | None = None) -> AttributeOutput:
        r"""Attribute features, values, gates and the fused context of each agent.

        Parameters
        ----------
        context : Tensor
            ``(N, K, D)`` mode features $F_{\text{context}}$, ``K >= 1``, ``D == dim``, in the
            dtype of the module's parameters (or, under autocast, any floating dtype but
            float64: autocast leaves float64 alone, so float64 must meet float64).
        valid : Tensor, optional
            ``(N, K)`` bool, True = valid mode. Invalid modes are left out of
            $F_{\text{scene}}$ (a mean over the valid modes) and of the attention, and their
            ``fused`` rows are ``context`` unchanged. An agent with no valid mode gets zero
            attribute features and ``fused == context``.

        Returns
        -------
        AttributeOutput
            ``features (N, 3, D)``, ``values (N, 3)``, ``gates (N, 3)``, ``fused (N, K, D)``.
        """
        check_features("context", context, "(N, K, D)", 3)
        n, k, d = context.shape
        if k < 1 or d != self.dim:
            raise ValueError(
                f"context must be (N, K, {self.dim}) with K >= 1, got {tuple(context.shape)}"
            )
        self._check_dtype(context)
        valid = check_valid("valid", valid, (n, k), context.device) if valid is not None else None

        scene = _scene_feature(context, valid)  # F_scene, (N, D)
        features = self._attribute_features(context, scene, valid)  # F_e, F_r, F_s, (N, 3, D)
        values = torch.cat(
            [head(features[:, a]) for a, head in enumerate(self.value_heads.values())], dim=1
        )  # y_e, y_r, y_s, (N, 3)
        gates = self._gates(scene).to(features.dtype)  # g, (N, 3)
        gated = (gates.unsqueeze(2) * features).sum(dim=1)  # F_gated, (N, D)
        fused = context + gated.unsqueeze(1)  # F_fused, broadcast over the K modes
        if valid is not None:
            fused = torch.where(valid.unsqueeze(2), fused, context)
        return AttributeOutput(features, values, gates, fused)

    def _attribute_features(self, context: Tensor, scene: Tensor, valid: Tensor | None) -> Tensor:
        """``(N, 3, D)``: each attribute's query $q_a + F_{scene}$ attends over the modes."""
        ignore = None
        if valid is not None:
            has_mode = valid.any(dim=1)
            # an agent without valid modes attends to all of them (finite) and is zeroed below
            ignore = ~valid & has_mode.unsqueeze(1)
            if ignore.numel() == 0:  # MultiheadAttention cannot reshape an empty padding mask
                ignore = None
        parts = []
        for query, attention in zip(self.queries, self.attention.values(), strict=True):
            attended, _ = attention(
                (query + scene).unsqueeze(1),
                context,
                context,
                key_padding_mask=ignore,
                need_weights=False,
            )
            parts.append(attended)
        features = torch.cat(parts, dim=1)
        if valid is not None:
            features = features * has_mode[:, None, None].to(features.dtype)
        return features

    def _gates(self, scene: Tensor) -> Tensor:
        r"""$g = \sigma(\phi_g(F_{scene}))$, ``(N, 3)``; under autocast in the parameters' dtype.

        $F_{scene}$ is a mean of the context, so it arrives in the context's dtype (float32 in
        the usual mixed-precision setup); $\phi_g$ is small (``O(N D hidden)``). Rounding its
        ReLU's pre-activations to bfloat16 flips the ReLU for about 0.1 % of them, each flip
        switching that unit's whole gradient on or off, which made ``gate.0``'s gradient
        drift ~4e-2 from float32, ten times the rest of the module (see the class Notes).
        """
        if not _autocast_enabled(scene.device.type):
            return torch.sigmoid(self.gate(scene))
        with torch.autocast(device_type=scene.device.type, enabled=False):
            return torch.sigmoid(self.gate(scene.to(self.queries.dtype)))

    def _check_dtype(self, context: Tensor) -> None:
        expected = self.queries.dtype
        if context.dtype == expected:
            return
        if not _autocast_enabled(context.device.type):
            raise TypeError(
                f"context must have the dtype of the module's parameters ({expected}), got "
                f"{context.dtype}; convert one of them or run under autocast"
            )
        if torch.float64 in (expected, context.dtype):  # else a dtype clash inside the attention
            raise TypeError(
                f"context must have the dtype of the module's parameters ({expected}), got "
                f"{context.dtype}: autocast leaves float64 alone, so convert one of them"
            )

    def extra_repr(self) -> str:
        return (
            f"dim={self.dim}, num_heads={self.num_heads}, hidden={self.hidden}, "
            f"dropout={self.dropout}"
        )


def attribute_loss(
    values: Tensor,
    targets: Tensor,
    valid: Tensor | None = None,
    reduction: str = "mean",
) -> Tensor:
    r"""Auxiliary attribute supervision $L_{attr}$: squared error of the predicted attributes.

    Per sample $i$, the squared L2 norm over its valid attributes $A_i \subseteq \{e, r, s\}$,

    $$
    L_{attr, i} = \sum_{a \in A_i} (\hat y_{i,a} - y_{i,a})^2 ,
    $$

    which is the paper's $\| [\hat y_e, \hat y_r, \hat y_s] - [y_e, y_r, y_s] \|_2^2$ when
    every attribute is valid. ``"mean"`` averages $L_{attr, i}$ over the samples with at least
    one valid attribute; with everything valid it equals ``3 * F.mse_loss(values, targets)``
    (`torch.nn.functional.mse_loss` averages over the $3N$ entries instead).

    Parameters
    ----------
    values : Tensor
        ``(N, 3)`` predictions $\hat y_e, \hat y_r, \hat y_s$ (`AttributeOutput.values`).
    targets : Tensor
        ``(N, 3)`` ground-truth attributes $y_e, y_r, y_s$, best normalised to one scale.
        Missing entries must be finite (e.g. 0) and marked in ``valid``.
    valid : Tensor, optional
        Bool, True = valid: ``(N,)`` per sample or ``(N, 3)`` per entry (e.g. a collision
        risk that is undefined without neighbours). ``None`` means all valid.
    reduction : {"mean", "sum", "none"}
        ``"none"`` returns ``(N,)``, $L_{attr, i}$ per sample (0 where nothing is valid).

    Returns
    -------
    Tensor
        Scalar, or ``(N,)`` for ``reduction="none"``; float32 (float64 if an input is
        float64), also under autocast. With nothing valid, a zero connected to the graph.

    Raises
    ------
    ValueError
        For finite ``values`` and ``targets`` so far apart that the loss overflows its dtype
        (an entry with $|\hat y - y|$ beyond about 1e19 in float32 or 1e154 in float64, or a
        sum of many just below), rather than returning inf: like the library's other overflow
        checks, the result is finite or an error. Masked entries never overflow it.

    Examples
    --------
    >>> values = torch.randn(4, 3, requires_grad=True)
    >>> targets = torch.rand(4, 3)
    >>> has_neighbours = torch.tensor([True, False, True, True])
    >>> valid = torch.ones(4, 3, dtype=torch.bool)
    >>> valid[:, 1] = has_neighbours  # y_r is undefined without neighbours
    >>> attribute_loss(values, targets, valid).backward()
    """
    check_features("values", values, "(N, 3)", 2, width=len(_ATTRIBUTES))
    check_features("targets", targets, "(N, 3)", 2)
    if targets.shape != values.shape:
        raise ValueError(
            f"targets must be {tuple(values.shape)} like values, got {tuple(targets.shape)}"
        )
    check_choice("reduction", reduction, REDUCTIONS)
    n = values.shape[0]
    entry_valid = _check_attribute_mask(valid, n, values.device)

    with torch.autocast(device_type=values.device.type, enabled=False):
        dtype = torch.promote_types(compute_dtype(values), compute_dtype(targets))
        predicted = values.to(dtype)
        difference = predicted - targets.to(dtype)  # (N, 3)
        if entry_valid is None:
            sample_valid = torch.ones(n, dtype=torch.bool, device=values.device)
        else:
            # masked before squaring: a masked entry that overflows gives no inf * 0 = NaN grad
            difference = torch.where(entry_valid, difference, 0.0)
            sample_valid = entry_valid.any(dim=1)
        per_sample = difference.square().sum(dim=1)  # L_attr,i, (N,)
    loss = reduce_loss(per_sample, sample_valid, reduction, predicted)
    if not all_finite(loss):  # finite inputs (checked above) whose squared error overflows
        raise ValueError(
            f"values and targets are too far apart for {dtype}: the squared error overflows it "
            f"(|values - targets| reaches {float(difference.abs().max()):.3g}; {dtype} holds "
            f"the square of at most {math.sqrt(torch.finfo(dtype).max):.2g}, and a sum of "
            "squares less); rescale them (normalised attributes are O(1), see "
            "AttributeNormalizer) or pass float64"
        )
    return loss


def _scene_feature(context: Tensor, valid: Tensor | None) -> Tensor:
    r"""$F_{scene}$, ``(N, D)``: the mean of the (valid) modes; 0 for an agent without any."""
    if valid is None:
        return context.mean(dim=1)
    weight = valid.to(context.dtype).unsqueeze(2)  # (N, K, 1)
    return (context * weight).sum(dim=1) / weight.sum(dim=1).clamp(min=1)


def _autocast_enabled(device_type: str) -> bool:
    try:
        return torch.is_autocast_enabled(device_type)
    except TypeError:  # torch < 2.4 takes no device type
        if device_type == "cpu":
            return torch.is_autocast_cpu_enabled()
        return torch.is_autocast_enabled()


def _check_attribute_mask(valid: Tensor | None, n: int, device: torch.device) -> Tensor | None:
    """``valid`` as an ``(n, 3)`` bool tensor, or None when every entry is valid."""
    if valid is None:
        return None
    shapes = f"({n},) or ({n}, 3)"
    if not isinstance(valid, Tensor) or valid.dtype != torch.bool:
        raise TypeError(f"valid must be a bool tensor of shape {shapes}, got {describe(valid)}")
    if valid.shape == (n,):
        valid = valid.unsqueeze(1).expand(n, len(_ATTRIBUTES))
    elif valid.shape != (n, len(_ATTRIBUTES)):
        raise ValueError(f"valid must be {shapes}, got {tuple(valid.shape)}")
    return valid.to(device)
