"""Shared by the AMCLLoss tests: oracle-aware float64 modules, hypothesis cases, seeded batches."""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any

import torch
from hypothesis import strategies as st
from oracles import amcl_oracle
from torch.nn.functional import normalize

from longtail_contrast import AMCLLoss

F64 = torch.float64
TOL = {"rtol": 1e-6, "atol": 1e-6}
EXACT = {"rtol": 1e-9, "atol": 1e-9}  # for invariances that hold exactly in float64


def unit(x: torch.Tensor) -> torch.Tensor:
    return normalize(x, dim=-1)


def fill_queue(
    loss: AMCLLoss, keys: torch.Tensor, indices: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Enqueue (already normalised) keys the way the loss itself would, return the contents."""
    loss.queue.enqueue(keys, indices)
    return loss.queue.contents()


def oracle_for(
    loss: AMCLLoss, query: torch.Tensor, key: torch.Tensor, **kwargs: Any
) -> torch.Tensor:
    """The oracle with the module's hyper-parameters and its current queue contents."""
    queue_keys, queue_indices = loss.queue.contents()
    options = _OPTIONS[loss]
    return amcl_oracle(
        query,
        key,
        queue_keys=queue_keys,
        queue_indices=queue_indices,
        **{name: options[name] for name in _ORACLE_OPTIONS},
        **kwargs,
    )


_DEFAULTS: dict[str, Any] = {
    "num_negatives": 256,
    "temperature": 0.07,
    "weight_temperature": 0.1,
    "weight_norm": "sum",
    "detach_weights": True,
    "exclude_same_index": True,
}
_ORACLE_OPTIONS = tuple(_DEFAULTS)
_OPTIONS: weakref.WeakKeyDictionary[AMCLLoss, dict[str, Any]] = weakref.WeakKeyDictionary()


def make_loss(**kwargs: Any) -> AMCLLoss:
    """A float64 AMCLLoss (queue in float64 too) that remembers its options for the oracle."""
    kwargs.setdefault("reduction", "none")
    loss = AMCLLoss(**kwargs).double()
    _OPTIONS[loss] = {**_DEFAULTS, **kwargs}
    return loss


@dataclass
class AmclCase:
    """One hypothesis-drawn scenario: module options, a queue pre-fill and a batch."""

    options: dict[str, Any]
    queue_keys: torch.Tensor
    queue_indices: torch.Tensor
    query: torch.Tensor
    key: torch.Tensor
    indices: torch.Tensor | None
    mask: torch.Tensor | None

    def module(self, **overrides: Any) -> AMCLLoss:
        """A fresh module with the case's options (and overrides) and the pre-filled queue."""
        loss = make_loss(**{**self.options, **overrides})
        fill_queue(loss, self.queue_keys, self.queue_indices)
        return loss

    def kwargs(self) -> dict[str, Any]:
        return {"indices": self.indices, "valid": self.mask}


@st.composite
def amcl_cases(draw: st.DrawFn, *, min_prefill: str = "empty") -> AmclCase:
    fills = ["empty", "partial", "full", "wrapped"]
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 6))
    d = draw(st.integers(2, 5))
    size = draw(st.integers(1, 8))
    fill = draw(st.sampled_from(fills[fills.index(min_prefill) :]))
    if fill == "empty":
        count = 0
    elif fill == "partial":
        count = draw(st.integers(1, max(size - 1, 1)))
    elif fill == "full":
        count = size
    else:
        count = size + draw(st.integers(1, 5))
    options = {
        "dim": d,
        "queue_size": size,
        "num_negatives": draw(st.integers(1, 10)),
        "temperature": draw(st.sampled_from([0.05, 0.07, 0.2, 1.0])),
        "weight_temperature": draw(st.sampled_from([0.05, 0.1, 1.0, 10.0])),
        "weight_norm": draw(st.sampled_from(["sum", "mean"])),
        "detach_weights": draw(st.booleans()),
        "exclude_same_index": draw(st.booleans()),
    }
    with_indices = draw(st.booleans())
    with_mask = draw(st.booleans())
    g = torch.Generator().manual_seed(seed)
    queue_keys = unit(torch.randn(count, d, generator=g, dtype=F64))
    queue_indices = torch.randint(-1, 5, (count,), generator=g)
    query = torch.randn(n, d, generator=g, dtype=F64)
    key = query + 0.7 * torch.randn(n, d, generator=g, dtype=F64)
    indices = torch.randint(0, 5, (n,), generator=g) if with_indices else None
    mask = torch.rand(n, generator=g) < 0.75 if with_mask else None
    return AmclCase(options, queue_keys, queue_indices, query, key, indices, mask)


def prefilled(d: int = 4, count: int = 6, seed: int = 0, **kwargs: Any) -> AMCLLoss:
    g = torch.Generator().manual_seed(seed)
    loss = make_loss(dim=d, queue_size=max(count, 1), **kwargs)
    fill_queue(loss, unit(torch.randn(count, d, generator=g, dtype=F64)), torch.arange(count))
    return loss


def batch(n: int, d: int, seed: int = 1, dtype: torch.dtype = F64) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    query = torch.randn(n, d, generator=g, dtype=F64)
    key = query + 0.5 * torch.randn(n, d, generator=g, dtype=F64)
    return query.to(dtype), key.to(dtype)
