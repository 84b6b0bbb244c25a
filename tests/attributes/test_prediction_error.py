"""Prediction error (eq. 1): the minimum over modes of the displacement at the last valid step."""

from __future__ import annotations

import math

import torch
from _trajectories import (
    EXACT,
    F32,
    F64,
    random_mask,
    t64,
)

from longtail_contrast.attributes import (
    prediction_error,
)


def test_prediction_error_hand_computed_min_over_modes_at_last_valid_step() -> None:
    gt = t64(
        [
            [[0, 0], [1, 0], [2, 0]],  # all valid: the final step t=2 counts
            [[0, 0], [1, 1], [9, 9]],  # last step invalid: t=1 counts
            [[0, 0], [5, 5], [4, 4]],  # gap in the middle: the last valid step is t=2
            [[7, 7], [7, 7], [7, 7]],  # nothing valid
        ]
    )
    valid = torch.tensor([[1, 1, 1], [1, 1, 0], [1, 0, 1], [0, 0, 0]], dtype=torch.bool)
    pred = torch.zeros(4, 2, 3, 2, dtype=F64)
    pred[0, 0, 2] = t64([5, 4])  # |(3, 4)| = 5
    pred[0, 1, 2] = t64([2, 12])  # 12
    pred[0, 1, 1] = t64([1, 0])  # an exact hit at a step that is not the last: ignored
    pred[1, 0, 1] = t64([4, 5])  # |(3, 4)| = 5
    pred[1, 1, 1] = t64([1, 3])  # 2
    pred[1, 1, 2] = t64([9, 9])  # exact hit at the invalid final step: ignored
    pred[2, 0, 2] = t64([4, 4.5])  # 0.5
    pred[2, 1, 2] = t64([10, 12])  # 10
    pred[3] = 100.0
    out = prediction_error(pred, gt, valid)
    assert out.shape == (4,)
    assert out.dtype == F64
    torch.testing.assert_close(out, t64([5.0, 2.0, 0.5, 0.0]), **EXACT)


def test_prediction_error_all_valid_by_default_and_single_mode() -> None:
    gt = t64([[[0, 0], [3, 4]]])
    pred = t64([[[[100, 100], [0, 0]]]])  # K=1, final displacement |(3, 4)| = 5
    torch.testing.assert_close(prediction_error(pred, gt), t64([5.0]), **EXACT)
    torch.testing.assert_close(prediction_error(pred, gt, None), t64([5.0]), **EXACT)


def test_prediction_error_float32_matches_float64() -> None:
    g = torch.Generator().manual_seed(0)
    pred = 20 * torch.randn(50, 6, 12, 2, generator=g, dtype=F64)
    gt = 20 * torch.randn(50, 12, 2, generator=g, dtype=F64)
    valid = random_mask(g, (50, 12), 0.3)
    ref = prediction_error(pred, gt, valid)
    out = prediction_error(pred.float(), gt.float(), valid)
    assert out.dtype == F32
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-4)
    # oracle: loop over samples
    for n in range(50):
        steps = valid[n].nonzero()
        if len(steps) == 0:
            assert ref[n] == 0
            continue
        t = int(steps[-1])
        expected = min(float((pred[n, k, t] - gt[n, t]).norm()) for k in range(6))
        assert math.isclose(float(ref[n]), expected, rel_tol=1e-12, abs_tol=1e-12)


def test_prediction_error_padding_time_steps_changes_nothing() -> None:
    g = torch.Generator().manual_seed(1)
    pred = torch.randn(8, 3, 5, 2, generator=g, dtype=F64)
    gt = torch.randn(8, 5, 2, generator=g, dtype=F64)
    valid = random_mask(g, (8, 5), 0.3)
    ref = prediction_error(pred, gt, valid)
    pad_pred = torch.cat([pred, torch.zeros(8, 3, 2, 2, dtype=F64)], dim=2)
    pad_gt = torch.cat([gt, torch.zeros(8, 2, 2, dtype=F64)], dim=1)
    pad_valid = torch.cat([valid, torch.zeros(8, 2, dtype=torch.bool)], dim=1)
    torch.testing.assert_close(prediction_error(pad_pred, pad_gt, pad_valid), ref, **EXACT)


def test_prediction_error_without_time_steps_is_zero() -> None:
    # T = 0: no sample has a valid step, so every value is the documented 0
    out = prediction_error(torch.zeros(2, 3, 0, 2, dtype=F64), torch.zeros(2, 0, 2, dtype=F64))
    assert out.tolist() == [0.0, 0.0]
