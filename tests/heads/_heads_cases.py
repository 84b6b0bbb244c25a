"""Shared by the AttributeHeads tests: seeded float64 modules, contexts, mode masks, outputs."""

from __future__ import annotations

import torch

from longtail_contrast.heads import AttributeHeads, AttributeOutput

F64 = torch.float64
EXACT = {"rtol": 1e-12, "atol": 1e-12}  # invariances that hold up to float64 rounding


def make_heads(dim: int = 8, num_heads: int = 2, seed: int = 0, **kwargs) -> AttributeHeads:
    torch.manual_seed(seed)
    return AttributeHeads(dim, num_heads=num_heads, **kwargs).double()


def make_context(n: int, k: int, d: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, k, d, generator=g, dtype=F64)


def make_mask(n: int, k: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, k, generator=g) < 0.6


def assert_outputs_close(actual: AttributeOutput, expected: AttributeOutput, **tol) -> None:
    for name, a, e in zip(AttributeOutput._fields, actual, expected, strict=True):
        torch.testing.assert_close(a, e, **tol, msg=lambda m, name=name: f"{name}: {m}")
