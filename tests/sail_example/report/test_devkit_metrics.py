"""The library's metrics agree with nuscenes-devkit's MinADEK, MinFDEK and MissRateTopK."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from longtail_contrast.metrics import min_ade, min_fde, miss_rate

metrics = pytest.importorskip("nuscenes.eval.prediction.metrics")
data_classes = pytest.importorskip("nuscenes.eval.prediction.data_classes")

KS = [1, 5, 10, 25]


@pytest.fixture(scope="module")
def predictions() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """40 targets, 25 modes over 12 steps, spread so that about half miss at 2 m."""
    generator = torch.Generator().manual_seed(0)
    gt = torch.randn(40, 12, 2, generator=generator).cumsum(1)
    pred = gt.unsqueeze(1) + 1.5 * torch.randn(40, 25, 12, 2, generator=generator).cumsum(2) / 3
    logits = torch.randn(40, 25, generator=generator)  # distinct: no ties in the ranking
    return pred.double(), gt.double(), torch.softmax(logits, -1).double()


def devkit(metric: object, pred: torch.Tensor, gt: torch.Tensor, probs: torch.Tensor) -> np.ndarray:
    """``(N, len(KS))``: the devkit metric per sample."""
    rows = []
    for i in range(len(gt)):
        prediction = data_classes.Prediction("inst", "sample", pred[i].numpy(), probs[i].numpy())
        rows.append(np.asarray(metric(gt[i].numpy(), prediction)).reshape(-1))
    return np.stack(rows)


@pytest.mark.parametrize(
    ("devkit_metric", "ours"), [("MinADEK", min_ade), ("MinFDEK", min_fde)], ids=["ade", "fde"]
)
def test_min_displacement_k(
    predictions: tuple[torch.Tensor, ...], devkit_metric: str, ours: object
) -> None:
    pred, gt, probs = predictions
    metric = getattr(metrics, devkit_metric)(KS, [metrics.RowMean()])
    expected = devkit(metric, pred, gt, probs)
    for column, k in enumerate(KS):
        values = ours(pred, gt, probs=probs, k=k).numpy()
        np.testing.assert_allclose(values, expected[:, column], rtol=1e-12, atol=1e-12)


def test_miss_rate_top_k_is_the_any_step_criterion(predictions: tuple[torch.Tensor, ...]) -> None:
    pred, gt, probs = predictions
    expected = devkit(metrics.MissRateTopK(KS, [metrics.RowMean()], 2.0), pred, gt, probs)
    assert 0.1 < expected[:, 1].mean() < 0.9  # the data exercise both outcomes
    for column, k in enumerate(KS):
        ours = miss_rate(pred, gt, probs=probs, k=k, threshold=2.0, criterion="any").numpy()
        np.testing.assert_array_equal(ours, expected[:, column])
    # the final-step criterion is a different, weaker one: never more misses
    final = miss_rate(pred, gt, probs=probs, k=5, threshold=2.0, criterion="final").numpy()
    assert (final <= expected[:, 1]).all() and (final < expected[:, 1]).any()
