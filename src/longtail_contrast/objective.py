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

from ._checks import check_choice, check_features, check_labels, check_valid
from .clustering import EvolvingFeatureClustering
from .heads import AttributeHeads, attribute_loss
from .losses import AMCLLoss, FDCLLoss
from .momentum import CosineMomentumSchedule, MomentumEncoder

__all__ = ["LongTailObjective", "agent_indices"]

REDUCTIONS = ("mean", "sum")


class LongTailObjective(nn.Module):
    r"""The attribute, AMCL and FDCL terms of SAIL with all their state.

    Per call, for ``N`` agents (flat, PyG style: agents of every scene of the batch in one
    tensor) with embeddings $z$ ``(N, D)``:

    * $L_{attr}$ (with ``attributes``): the attribute heads see $z$ as one mode and predict
      $(\hat y_e, \hat y_r, \hat y_s)$, supervised by `attribute_loss`;
    * $L_{amcl}$ (with ``key``): `AMCLLoss` of $z$ against the momentum encoder's embedding
      of the positive view (`key`) and the queue of past keys;
    * $L_{fdcl}$ (with ``view``): `FDCLLoss` of the two online views $(z, z')$ under EFC's
      pseudo-labels of ``indices`` (``-1``, i.e. only the other view, before the first
      clustering).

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
    attribute_heads : bool
        Own an `AttributeHeads` for $L_{attr}$ (``attribute_head`` holds it).
    efc_backend : str
        EFC's k-means backend (``"faiss"``, ``"torch"`` or ``"auto"``).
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
        attribute_heads: bool = True,
        efc_backend: str = "faiss",
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        if len(lambdas) != 3 or any(not float(w) >= 0 for w in lambdas):
            raise ValueError(f"lambdas must be three weights >= 0, got {lambdas}")
        self.dim = int(dim)
        self.lambdas = tuple(float(w) for w in lambdas)
        self.reduction = check_choice("reduction", reduction, REDUCTIONS)
        base, final = momentum
        self.key_encoder = MomentumEncoder(encoder, CosineMomentumSchedule(base, final, epochs))
        self.amcl = AMCLLoss(self.dim, queue_size, num_negatives, reduction=self.reduction)
        self.fdcl = FDCLLoss(reduction=self.reduction)
        self.efc = EvolvingFeatureClustering(
            num_samples, self.dim, num_clusters, warmup_epochs, recluster_every, efc_backend
        )
        self.attribute_head = AttributeHeads(self.dim) if attribute_heads else None
        self.last_terms: dict[str, Tensor] = {}  # detached, for logging (not state)

    def key(self, *args: Any, **kwargs: Any) -> Any:
        """The momentum encoder's output on the given inputs, without grad: AMCL's ``key``
        (whatever the encoder returns, e.g. QCNet's ``scene_enc`` dict)."""
        return self.key_encoder(*args, **kwargs)

    def forward(
        self,
        embedding: Tensor,
        indices: Tensor,
        *,
        key: Tensor | None = None,
        view: Tensor | None = None,
        attributes: Tensor | None = None,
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
        valid : Tensor, optional
            ``(N,)`` bool, True = an agent the terms use (e.g. QCNet's target agents).

        Returns
        -------
        dict[str, Tensor]
            Scalars: ``"attr"``, ``"amcl"``, ``"fdcl"`` (those computed, each already times
            its λ) and ``"loss"``, their sum.
        """
        check_features("embedding", embedding, "(N, D)", 2)
        n = embedding.shape[0]
        if embedding.shape[1] != self.dim:
            raise ValueError(f"embedding must be (N, {self.dim}), got {tuple(embedding.shape)}")
        check_labels("indices", indices, n)
        mask = check_valid("valid", valid, (n,), embedding.device)
        if bool(mask.any()) and (
            int(indices[mask].min()) < 0 or int(indices[mask].max()) >= self.efc.num_samples
        ):
            raise ValueError(f"indices of valid agents must lie in [0, {self.efc.num_samples})")
        # invalid agents take no part, whatever their ids (agent_indices gives them -1)
        indices = torch.where(mask, indices, torch.zeros_like(indices))
        lambda_attr, lambda_amcl, lambda_fdcl = self.lambdas
        terms: dict[str, Tensor] = {}
        if attributes is not None:
            if self.attribute_head is None:
                raise ValueError("attributes given, but the objective has no attribute heads")
            values = self.attribute_head(embedding.unsqueeze(1)).values
            terms["attr"] = lambda_attr * attribute_loss(
                values, attributes, mask, reduction=self.reduction
            )
        if key is not None:
            terms["amcl"] = lambda_amcl * self.amcl(embedding, key, indices=indices, mask=mask)
        if view is not None:
            if view.shape != embedding.shape:
                raise ValueError(
                    f"view must match embedding {tuple(embedding.shape)}, got {tuple(view.shape)}"
                )
            labels = self.efc.labels(indices)
            pair = torch.stack([embedding, view], dim=1)
            terms["fdcl"] = lambda_fdcl * self.fdcl(pair, labels, mask=mask)
        if self.training:  # on every rank, even one without a valid agent (a collective)
            self.efc.update(embedding.detach()[mask], indices[mask])
        # connected to the embedding and to the objective's own parameters (the attribute
        # heads) even when a term is not asked for: DDP with find_unused_parameters=False
        total = embedding.sum() * 0
        for parameter in self.parameters():
            if parameter.requires_grad:
                total = total + parameter.sum() * 0
        for value in terms.values():
            total = total + value
        terms["loss"] = total
        self.last_terms = {name: value.detach() for name, value in terms.items()}
        return terms

    def step(self, progress: float) -> float:
        """After each optimiser step: the momentum update at ``progress`` (fractional
        epochs); returns the momentum used."""
        return self.key_encoder.update(progress)

    def on_epoch_end(self, epoch: int) -> bool:
        """After epoch ``epoch`` (1-based count of finished epochs): EFC's schedule; returns
        whether it re-clustered."""
        return self.efc.step(epoch)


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
        ``(N,)`` int64; use ``num_samples = num_scenes * max_agents`` for the objective.
    """
    if not isinstance(batch, Tensor) or batch.dim() != 1:
        raise ValueError(f"batch must be an (N,) integer tensor, got {type(batch).__name__}")
    n = batch.shape[0]
    check_labels("batch", batch, n)
    check_labels("scene_indices", scene_indices, scene_indices.shape[0])
    if int(max_agents) < 1:
        raise ValueError(f"max_agents must be >= 1, got {max_agents}")
    mask = check_valid("valid", valid, (n,), batch.device)
    if n and (int(batch.min()) < 0 or int(batch.max()) >= scene_indices.shape[0]):
        raise ValueError(f"batch must lie in [0, {scene_indices.shape[0]}), the graphs given")
    counted = mask.long()
    # the position of each agent among the valid agents of its graph
    order = torch.argsort(batch, stable=True)
    running = counted[order].cumsum(0)
    first = torch.zeros(scene_indices.shape[0], dtype=torch.long, device=batch.device)
    sizes = torch.bincount(batch[mask], minlength=scene_indices.shape[0])
    first[1:] = sizes.cumsum(0)[:-1]
    position = torch.empty_like(batch)
    position[order] = running - 1 - first[batch[order]]
    if bool(mask.any()) and int(position[mask].max()) >= max_agents:
        raise ValueError(f"a scene has more than max_agents={max_agents} valid agents")
    ids = scene_indices.to(batch.device)[batch] * max_agents + position
    return torch.where(mask, ids, torch.full_like(ids, -1))
