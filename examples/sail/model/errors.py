"""A model's predictions of a prepared split, in the samples' order, and their per-sample
errors: what evaluation, validation and the studies read."""

from __future__ import annotations

import torch
from torch import Tensor
from tqdm import tqdm

from longtail_contrast.metrics import min_ade, min_fde

from ..data.prepared import Prepared
from .predictor import SAILPredictor

__all__ = ["predict", "sample_errors"]


@torch.no_grad()
def predict(model: SAILPredictor, data: Prepared, batch_size: int = 256) -> tuple[Tensor, Tensor]:
    """``(positions (N, K, T_f, 2), probs (N, K))`` of the model on every sample, in the
    samples' order (the batches keep each scene's targets together)."""
    model.eval()
    order = data.scenes.order()
    positions, probs = [], []
    for indices in tqdm(order.split(batch_size), desc="predict", leave=False):
        loc, prob = model.predict(data.scenes.batch(indices))
        positions.append(loc)
        probs.append(prob)
    back = torch.empty_like(order)
    back[order] = torch.arange(len(order))
    return torch.cat(positions)[back], torch.cat(probs)[back]


def sample_errors(model: SAILPredictor, data: Prepared) -> dict[str, Tensor]:
    """``(N,)`` per-sample errors: ``ade``/``fde`` over all modes (best of K) and
    ``ade1``/``fde1`` of the most probable mode."""
    positions, probs = predict(model, data)
    future, valid = data.samples.future, data.samples.future_valid
    return {
        "ade": min_ade(positions, future, valid),
        "fde": min_fde(positions, future, valid),
        "ade1": min_ade(positions, future, valid, probs, k=1),
        "fde1": min_fde(positions, future, valid, probs, k=1),
    }
