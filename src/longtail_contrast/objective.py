r"""SAIL's long-tail objective for any predictor, as one module (SAIL §3.10).

$$
L = L_{task} + \lambda_1 L_{attr} + \lambda_2 L_{amcl} + \lambda_3 L_{fdcl}
$$

`LongTailObjective` owns everything but $L_{task}$: the momentum copy of the predictor's
encoder with the cosine schedule, AMCL with its queue, EFC's memory bank and pseudo-labels,
FDCL, the attribute heads and the λ weights. A predictor adds it to its ``training_step``:

```python
terms = objective(embedding, indices, key=objective.key(view_inputs), view=view_embedding,
                  attributes=normalised_attributes, valid=mask)
loss = task_loss + terms["loss"]
...
objective.step(epoch + (step + 1) / steps_per_epoch)  # after optimizer.step()
objective.on_epoch_end(epoch + 1)                      # EFC's schedule
```
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .checks import (
    SCALAR_REDUCTIONS,
    argument_names,
    check_choice,
    check_count,
    check_features,
    check_labels,
    check_reals,
    check_valid,
    connected_zero,
)
from .clustering import EvolvingFeatureClustering
from .heads import AttributeHeads, AttributeOutput, attribute_loss
from .losses import AMCLLoss, FDCLLoss
from .momentum import CosineMomentumSchedule, MomentumEncoder

__all__ = ["LongTailObjective"]

FDCL_VIEWS = ("online", "key")


class LongTailObjective(nn.Module):
    r"""The attribute, AMCL and FDCL terms of SAIL with all their state.

    Per call, for ``N`` agents (flat, PyG style: agents of every scene of the batch in one
    tensor) with embeddings $z$ ``(N, D)``:

    * $L_{attr}$ (with ``attributes``): the attribute heads see $z$ as one mode and predict
      $(\hat y_e, \hat y_r, \hat y_s)$, supervised by `attribute_loss`;
    * $L_{amcl}$ (with ``key``): `AMCLLoss` of $z$ against the momentum encoder's embedding
      of the positive view (`key`) and the queue of past keys;
    * $L_{fdcl}$ (with ``view``, or ``key`` when ``fdcl_view="key"``): `FDCLLoss` of the two
      views $(z, z')$ under EFC's pseudo-labels of ``indices``; by default, as the paper's
      warm-up trains AMCL alone, a zero until the first clustering (with
      ``fdcl_during_warmup``, labels ``-1`` there: only the other view is a positive).

    A predictor whose decoder reads attribute-aware features (the paper's ADP) calls `fuse` on
    its mode features, decodes ``fused`` and passes ``values`` as ``attribute_values``; then
    $L_{attr}$ supervises the heads the decoder reads. A predictor that owns its heads (the
    reference predictor) passes them as ``attribute_heads``: the objective then uses them.

    A term whose input is not given is left out; each term is weighted by its λ, and
    ``"loss"`` is their sum. In training mode the valid embeddings also enter EFC's memory
    bank. Every term is graph-connected even when no agent is valid, and ``"loss"`` is also
    connected to the attribute heads when ``attributes`` is not given, so DDP with
    ``find_unused_parameters=False`` never sees an unused parameter.

    Parameters
    ----------
    encoder : nn.Module
        The predictor's online module whose output is the embedding; its momentum copy gives
        AMCL's keys (`key`). Pass the bare module, not a DDP wrapper.
    dim : int
        $D$.
    num_samples : int
        Size of the index space of ``indices`` (EFC's memory-bank rows); see `agent_indices`.
    lambdas : tuple[float, float, float]
        $(\lambda_1, \lambda_2, \lambda_3)$; paper: (1, 1, 0.1).
    epochs : float
        Training length for the cosine momentum schedule; paper: 120.
    momentum : tuple[float, float]
        $(m_b, m_f)$ of `CosineMomentumSchedule`; paper: (0.95, 0.999).
    num_clusters, warmup_epochs, recluster_every
        EFC's $C$ (5), warm-up (10) and period (5); ``recluster_every=None`` clusters once.
    queue_size, num_negatives
        AMCL's queue (4096) and mined negatives (256).
    attribute_heads : bool or AttributeHeads
        ``True``: own a new `AttributeHeads` for $L_{attr}$ (``attribute_heads`` holds it);
        an `AttributeHeads` instance: use it (shared with the predictor that owns it);
        ``False``: none.
    efc_backend : str
        EFC's k-means backend (``"auto"``, ``"faiss"`` or ``"torch"``; see
        `EvolvingFeatureClustering`).
    efc_seed : int
        Seed of EFC's k-means++ initialisation.
    efc_bank_dtype : torch.dtype
        Of EFC's memory bank, ``num_samples × D`` values held on the device and saved in
        every checkpoint (``torch.float16`` or ``torch.bfloat16`` halve it; k-means runs in
        float32 either way).
    efc_sharded : bool or None
        EFC's ``sharded``: under ``torch.distributed`` (``None``, the default) each rank
        holds ``num_samples / world_size`` rows of the bank and k-means runs on every rank.
    efc_normalize : bool
        Cluster the L2-normalised embeddings (the cosine geometry that AMCL and FDCL
        compare) instead of the raw ones (``False``, the paper's memory bank of encoded
        features).
    fdcl_during_warmup : bool
        ``False`` (the paper: the warm-up trains AMCL alone): $L_{fdcl}$ is a connected
        zero until EFC's first clustering. ``True``: FDCL from the first step, where each
        agent's only positive before the first clustering is its other view.
    fdcl_view : {"online", "key"}
        Where FDCL's second view comes from: ``"online"`` (the paper: a second online pass,
        ``view=``) or ``"key"``: the momentum copy's embedding that AMCL reads (``key=``), so
        that a step needs one online pass fewer (no gradient flows through the key).
    projection_dim : int, optional
        Hidden width of a projection head $g$ (Linear–ReLU–Linear to $D$, as SimCLR and MoCo
        v2) between the embedding and the contrastive terms: AMCL compares $g(z)$ with the
        momentum copy of $g$ on ``key``, FDCL compares $g(z)$ and $g(z')$; EFC and the
        attribute heads keep $z$. ``None`` (the paper): no head.
    reduction : {"mean", "sum"}
        Of every term over the valid agents.

    Examples
    --------
    >>> encoder = nn.Linear(6, 16)
    >>> objective = LongTailObjective(encoder, dim=16, num_samples=100, efc_backend="torch")
    >>> x, x_view, ids = torch.randn(8, 6), torch.randn(8, 6), torch.arange(8)
    >>> terms = objective(encoder(x), ids, key=objective.key(x_view), view=encoder(x_view),
    ...                   attributes=torch.randn(8, 3))
    >>> sorted(terms)
    ['amcl', 'attr', 'fdcl', 'loss']
    """

    def __init__(
        self,
        encoder: nn.Module,
        dim: int,
        num_samples: int,
        *,
        lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1),
        epochs: float = 120,
        momentum: tuple[float, float] = (0.95, 0.999),
        num_clusters: int = 5,
        warmup_epochs: int = 10,
        recluster_every: int | None = 5,
        queue_size: int = 4096,
        num_negatives: int = 256,
        attribute_heads: bool | AttributeHeads = True,
        efc_backend: str = "auto",
        efc_seed: int = 0,
        efc_bank_dtype: torch.dtype = torch.float32,
        efc_normalize: bool = False,
        efc_sharded: bool | None = None,
        fdcl_during_warmup: bool = False,
        fdcl_view: str = "online",
        projection_dim: int | None = None,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        self.lambdas = check_reals("lambdas", lambdas, 3)
        if any(not weight >= 0 for weight in self.lambdas):
            raise ValueError(f"lambdas must be three weights >= 0, got {lambdas!r}")
        if projection_dim is not None:
            projection_dim = check_count("projection_dim", projection_dim)
        self.dim = check_count("dim", dim)
        if isinstance(attribute_heads, AttributeHeads) and attribute_heads.dim != self.dim:
            raise ValueError(f"attribute_heads must have dim {dim}, got {attribute_heads.dim}")
        self.reduction = check_choice("reduction", reduction, SCALAR_REDUCTIONS)
        self.efc_normalize = bool(efc_normalize)
        self.fdcl_during_warmup = bool(fdcl_during_warmup)
        self.fdcl_view = check_choice("fdcl_view", fdcl_view, FDCL_VIEWS)
        base, final = check_reals("momentum", momentum, 2)
        with argument_names({"base": "momentum[0]", "final": "momentum[1]", "total": "epochs"}):
            schedule = CosineMomentumSchedule(base=base, final=final, total=epochs)
        self.key_encoder = MomentumEncoder(encoder, schedule)
        self.projection: nn.Module | None = None
        self.key_projection: MomentumEncoder | None = None
        if projection_dim is not None:
            self.projection = nn.Sequential(
                nn.Linear(self.dim, projection_dim), nn.ReLU(), nn.Linear(projection_dim, self.dim)
            )
            self.key_projection = MomentumEncoder(self.projection, schedule)
        self.amcl = AMCLLoss(
            self.dim, queue_size=queue_size, num_negatives=num_negatives, reduction=self.reduction
        )
        self.fdcl = FDCLLoss(reduction=self.reduction)
        efc_names = {"backend": "efc_backend", "seed": "efc_seed", "bank_dtype": "efc_bank_dtype"}
        with argument_names(efc_names):
            self.efc = EvolvingFeatureClustering(
                num_samples,
                self.dim,
                num_clusters=num_clusters,
                warmup_epochs=warmup_epochs,
                recluster_every=recluster_every,
                backend=efc_backend,
                seed=efc_seed,
                bank_dtype=efc_bank_dtype,
                sharded=efc_sharded,
            )
        if isinstance(attribute_heads, AttributeHeads):
            self.attribute_heads: AttributeHeads | None = attribute_heads
        else:
            self.attribute_heads = AttributeHeads(self.dim) if attribute_heads else None
        self.last_terms: dict[str, Tensor] = {}  # detached, for logging (not state)

    def key(self, *args: Any, **kwargs: Any) -> Any:
        """The momentum encoder's output on the given inputs, without grad: AMCL's ``key``
        (whatever the encoder returns, e.g. QCNet's ``scene_enc`` dict)."""
        return self.key_encoder(*args, **kwargs)

    def fuse(self, context: Tensor, *, valid: Tensor | None = None) -> AttributeOutput:
        """The attribute heads on a predictor's mode features (ADP's gated fusion).

        Parameters
        ----------
        context : Tensor
            ``(N, K, D)`` mode features $F_{context}$ of the agents.
        valid : Tensor, optional
            ``(N, K)`` bool, True = valid mode (as `AttributeHeads.forward`).

        Returns
        -------
        AttributeOutput
            ``fused`` ``(N, K, D)`` is $F_{fused}$, for the predictor's decoder; ``values``
            ``(N, 3)`` go to `forward` as ``attribute_values``.
        """
        if self.attribute_heads is None:
            raise ValueError("fuse needs attribute heads; the objective has none")
        return self.attribute_heads(context, valid=valid)

    def forward(
        self,
        embedding: Tensor,
        indices: Tensor,
        *,
        key: Tensor | None = None,
        view: Tensor | None = None,
        attributes: Tensor | None = None,
        attribute_values: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """The weighted long-tail terms and their sum.

        Parameters
        ----------
        embedding : Tensor
            ``(N, D)`` online embeddings of the agents (the first view).
        indices : Tensor
            ``(N,)`` int64 dataset-wide agent ids in ``[0, num_samples)``, stable across
            epochs (see `agent_indices`).
        key : Tensor, optional
            ``(N, D)`` momentum embeddings of the positive view (`key`), for $L_{amcl}$.
        view : Tensor, optional
            ``(N, D)`` online embeddings of the second view, for $L_{fdcl}$.
        attributes : Tensor, optional
            ``(N, 3)`` normalised $(y_e, y_r, y_s)$, for $L_{attr}$ (needs attribute heads).
        attribute_values : Tensor, optional
            ``(N, 3)`` the heads' predictions from `fuse` (with ``attributes``); by default
            the heads see the embedding as one mode.
        valid : Tensor, optional
            ``(N,)`` bool, True = an agent the terms use (e.g. QCNet's target agents).

        Returns
        -------
        dict[str, Tensor]
            Scalars: ``"attr"``, ``"amcl"``, ``"fdcl"`` (those computed, each already times
            its λ) and ``"loss"``, their sum.
        """
        mask = self._check(embedding, indices, key, view, attributes, attribute_values, valid)
        # invalid agents take no part, whatever their ids (agent_indices gives them -1)
        indices = torch.where(mask, indices, torch.zeros_like(indices))
        lambda_attr, lambda_amcl, lambda_fdcl = self.lambdas
        terms: dict[str, Tensor] = {}
        if attributes is not None:
            values = attribute_values
            if values is None:
                assert self.attribute_heads is not None  # checked in _check
                values = self.attribute_heads(embedding.unsqueeze(1)).values
            terms["attr"] = lambda_attr * attribute_loss(
                values, attributes, mask, reduction=self.reduction
            )
        query = embedding if self.projection is None else self.projection(embedding)
        if key is not None and self.key_projection is not None:
            key = self.key_projection(key)
        if key is not None:
            terms["amcl"] = lambda_amcl * self.amcl(query, key, indices=indices, valid=mask)
        second = view if self.fdcl_view == "online" else key
        if second is not None:
            if self.fdcl_during_warmup or self.efc.num_clusterings > 0:
                if second is view and self.projection is not None:
                    second = self.projection(view)
                pair = torch.stack([query, second], dim=1)
                terms["fdcl"] = lambda_fdcl * self.fdcl(pair, self.efc.labels(indices), valid=mask)
            else:  # the warm-up trains AMCL alone
                terms["fdcl"] = connected_zero(second)
        if self.training:  # on every rank, even one without a valid agent (a collective)
            stored = embedding.detach()[mask]
            if self.efc_normalize:
                stored = F.normalize(stored, dim=1)
            self.efc.update(stored, indices[mask])
        # connected to the embedding and to the objective's own parameters (the attribute
        # heads) even when a term is not asked for: DDP with find_unused_parameters=False
        trained = [parameter for parameter in self.parameters() if parameter.requires_grad]
        total = connected_zero(embedding, *trained)
        for value in terms.values():
            total = total + value
        terms["loss"] = total
        self.last_terms = {name: value.detach() for name, value in terms.items()}
        return terms

    def _check(
        self,
        embedding: Tensor,
        indices: Tensor,
        key: Tensor | None,
        view: Tensor | None,
        attributes: Tensor | None,
        attribute_values: Tensor | None,
        valid: Tensor | None,
    ) -> Tensor:
        """Every input of `forward` checked before any state changes; returns the valid
        mask."""
        check_features("embedding", embedding, f"(N, {self.dim})", 2, width=self.dim)
        n = embedding.shape[0]
        check_labels("indices", indices, n)
        mask = check_valid("valid", valid, (n,), embedding.device)
        if bool(mask.any()) and (
            int(indices[mask].min()) < 0 or int(indices[mask].max()) >= self.efc.num_samples
        ):
            largest = int(indices[mask].max())
            raise ValueError(
                f"indices of valid agents must lie in [0, {self.efc.num_samples}), got "
                f"[{int(indices[mask].min())}, {largest}]: size the objective from the data, "
                "num_samples = (largest scene index + 1) * max_agents (e.g. HiVT's seq_id is "
                "the CSV file number, so use max(seq_id) + 1 scenes)"
            )
        for name, value in (("key", key), ("view", view)):
            if value is None:
                continue
            check_features(name, value, f"({n}, {self.dim}) like embedding", 2)
            if value.shape != embedding.shape or value.device != embedding.device:
                raise ValueError(
                    f"{name} must match embedding {tuple(embedding.shape)} on "
                    f"{embedding.device}, got {tuple(value.shape)} on {value.device}"
                )
        if attributes is not None and self.attribute_heads is None:
            raise ValueError("attributes given, but the objective has no attribute heads")
        if view is not None and self.fdcl_view == "key":
            raise ValueError("fdcl_view='key' takes FDCL's second view from key: pass no view")
        if attribute_values is not None and attributes is None:
            raise ValueError("attribute_values given without the attributes they predict")
        for name, value in (("attributes", attributes), ("attribute_values", attribute_values)):
            if value is None:
                continue
            check_features(name, value, f"({n}, 3)", 2)
            if value.shape != (n, 3) or value.device != embedding.device:
                raise ValueError(
                    f"{name} must be ({n}, 3) on {embedding.device}, got "
                    f"{tuple(value.shape)} on {value.device}"
                    + (" (from fuse)" if name == "attribute_values" else "")
                )
        return mask

    def step(self, progress: float) -> float:
        """After each optimiser step: the momentum update at ``progress`` (fractional
        epochs) of the encoder's copy (and of the projection head's); returns the momentum
        used."""
        if self.key_projection is not None:
            self.key_projection.update(progress)
        return self.key_encoder.update(progress)

    def on_epoch_end(self, epoch: int) -> bool:
        """After epoch ``epoch`` (1-based count of finished epochs): EFC's schedule; returns
        whether it re-clustered."""
        return self.efc.recluster_if_due(epoch)
