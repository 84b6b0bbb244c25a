"""The one home of validation: counts, fractions, the connected zero, and that every class
reads its sizes through it (NumPy integers accepted, floats and bools refused)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from longtail_contrast import (
    AMCLLoss,
    AttributeGuidedAugmenter,
    AttributeHeads,
    EvolvingFeatureClustering,
    LongTailObjective,
    NegativeQueue,
    PseudoLabelBalancedSampler,
    agent_indices,
)
from longtail_contrast.attributes import AttributeNormalizer, constant_velocity, flat_attributes
from longtail_contrast.checks import check_count, check_fraction, connected_zero

SIZED = {
    "AMCLLoss": lambda value: AMCLLoss(value),
    "AMCLLoss queue": lambda value: AMCLLoss(8, queue_size=value),
    "NegativeQueue": lambda value: NegativeQueue(value, 4),
    "AttributeHeads": lambda value: AttributeHeads(value, num_heads=1),
    "EFC": lambda value: EvolvingFeatureClustering(value, 4),
    "EFC clusters": lambda value: EvolvingFeatureClustering(10, 4, num_clusters=value),
    "augmenter": lambda value: AttributeGuidedAugmenter(hidden=value),
    "sampler": lambda value: PseudoLabelBalancedSampler(lambda: torch.zeros(3), value),
    "sampler world_size": lambda value: PseudoLabelBalancedSampler(
        lambda: torch.zeros(3), 3, rank=0, world_size=value
    ),
    "AttributeNormalizer": lambda value: AttributeNormalizer(value),
    "objective dim": lambda value: LongTailObjective(nn.Linear(2, 4), value, 8),
    "objective projection_dim": lambda value: LongTailObjective(
        nn.Linear(2, 4), 4, 8, projection_dim=value
    ),
    "agent_indices": lambda value: agent_indices(torch.tensor([0]), torch.tensor([0]), value),
    "constant_velocity": lambda value: constant_velocity(torch.zeros(1, 2, 2), value),
    "flat_attributes": lambda value: flat_attributes(
        torch.zeros(2, 9, 2),
        torch.ones(2, 9, dtype=torch.bool),
        torch.tensor([0, 0]),
        history_steps=value,
        dt=0.5,
    ),
}


@pytest.mark.parametrize("make", SIZED.values(), ids=SIZED.keys())
def test_sizes_accept_numpy_integers_and_refuse_floats_and_bools(make) -> None:
    make(np.int64(4))
    for bad in (16.7, 4.0, True, "4"):  # not an integer: the wrong kind
        with pytest.raises(TypeError, match="must be an integer >= 1"):
            make(bad)
    with pytest.raises(ValueError, match="must be an integer >= 1, got 0"):  # a wrong value
        make(0)


def test_check_count_returns_a_python_int_and_names_the_argument() -> None:
    value = check_count("width", np.int32(3))
    assert value == 3 and type(value) is int
    with pytest.raises(ValueError, match=r"width must be an integer >= 2, got 1"):
        check_count("width", 1, 2)


def test_check_fraction_bounds() -> None:
    assert check_fraction("keep", 1.0) == 1.0
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"keep must lie in \(0, 1\]"):
            check_fraction("keep", bad)


def test_connected_zero_reaches_every_tensor() -> None:
    a, b = torch.randn(3, requires_grad=True), torch.randn(2, 2, requires_grad=True)
    zero = connected_zero(a, b)
    assert float(zero.detach()) == 0.0
    zero.backward()
    assert torch.equal(a.grad, torch.zeros(3)) and torch.equal(b.grad, torch.zeros(2, 2))


def test_connected_zero_stays_zero_where_the_finite_entries_sum_past_float32() -> None:
    """Entries near float32's maximum sum to inf (and ``sum() * 0`` to NaN): the zero reads
    only each tensor's first entry, so it stays 0 with a zero gradient."""
    big = torch.full((4,), 3e38, requires_grad=True)
    assert not bool(torch.isfinite(big.detach().sum()))  # the case: the sum overflows
    other = torch.tensor([-3e38, -3e38], requires_grad=True)
    zero = connected_zero(big, other)
    assert float(zero.detach()) == 0.0
    zero.backward()
    assert torch.equal(big.grad, torch.zeros(4)) and torch.equal(other.grad, torch.zeros(2))
