"""The small MLP that the attribute heads and the augmenter's policy are built from."""

from __future__ import annotations

from itertools import pairwise

from torch import nn


def mlp(
    inputs: int, hidden: int, outputs: int, *, depth: int = 2, zero_last: bool = False
) -> nn.Sequential:
    """``depth`` linear layers ``inputs → hidden → … → outputs`` with ReLU between them.

    ``zero_last`` zeroes the last layer's weight and bias, so the network starts at output 0
    (e.g. a uniform policy's logits).
    """
    widths = [inputs] + [hidden] * (depth - 1) + [outputs]
    layers: list[nn.Module] = []
    for index, (width_in, width_out) in enumerate(pairwise(widths)):
        if index:
            layers.append(nn.ReLU())
        layers.append(nn.Linear(width_in, width_out))
    last = layers[-1]
    assert isinstance(last, nn.Linear)
    if zero_last:
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
    return nn.Sequential(*layers)
