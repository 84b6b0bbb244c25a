"""Shared by the FDCLLoss tests: float64 defaults, seeded two-view features, hypothesis cases."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from hypothesis import strategies as st
from oracles import fdcl_oracle

from longtail_contrast import FDCLLoss

F64 = torch.float64
TOL = {"rtol": 1e-6, "atol": 1e-6}
EXACT = {"rtol": 1e-9, "atol": 1e-9}  # for invariances that hold exactly in float64
DEFAULTS: dict[str, Any] = {
    "temperature": 0.1,
    "alpha": 1 / 7,
    "focusing": 1.0,
    "weighting": "logit",
    "denominator": "decoupled",
    "detach_focus": True,
}


def two_views(n: int, d: int, seed: int, noise: float = 0.5) -> torch.Tensor:
    """(N, 2, D) float64 features whose two views are noisy copies of one vector."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(n, 1, d, generator=g, dtype=F64)
    return base + noise * torch.randn(n, 2, d, generator=g, dtype=F64)


def view_major(features: torch.Tensor) -> torch.Tensor:
    """(N, 2, D) -> (2N, D): row a is view a // N of sample a % N."""
    return torch.cat([features[:, 0], features[:, 1]], dim=0)


@dataclass
class FdclCase:
    options: dict[str, Any]
    features: torch.Tensor
    labels: torch.Tensor
    mask: torch.Tensor | None

    def module(self, **overrides: Any) -> FDCLLoss:
        return FDCLLoss(**{"reduction": "none", **self.options, **overrides})

    def oracle(self, features: torch.Tensor | None = None) -> torch.Tensor:
        return fdcl_oracle(
            self.features if features is None else features,
            self.labels,
            valid=self.mask,
            **self.options,
        )


@st.composite
def fdcl_cases(draw: st.DrawFn, *, with_masks: bool = True) -> FdclCase:
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 7))
    d = draw(st.integers(2, 5))
    # labels from {-1, 0, 1, 2}: "no pseudo-label", shared classes and singletons all occur
    labels = draw(st.lists(st.sampled_from([-1, 0, 1, 2]), min_size=n, max_size=n))
    mask = None
    if with_masks and draw(st.booleans()):
        mask = torch.tensor(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    options = {
        "temperature": draw(st.sampled_from([0.05, 0.1, 0.5, 1.0])),
        "alpha": draw(st.sampled_from([1 / 7, 0.3, 0.5, 0.9])),
        "focusing": draw(st.sampled_from([0.0, 1.0, 2.5])),
        "weighting": draw(st.sampled_from(["logit", "log_prob"])),
        "denominator": draw(st.sampled_from(["decoupled", "full"])),
        "detach_focus": draw(st.booleans()),
    }
    return FdclCase(options, two_views(n, d, seed), torch.tensor(labels), mask)
