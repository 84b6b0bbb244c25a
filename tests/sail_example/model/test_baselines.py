"""The built-in constant-velocity baseline and the per-sample FDE file reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from examples.sail.model.baselines import constant_velocity, load_fde
from longtail_contrast.metrics import min_fde


def test_constant_velocity_extrapolates_the_last_step() -> None:
    history = torch.tensor([[[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]]])
    pred = constant_velocity(history, future_steps=3)
    assert pred.shape == (1, 1, 3, 2)
    torch.testing.assert_close(pred[0, 0], torch.tensor([[3.0, 1.5], [4.0, 2.0], [5.0, 2.5]]))


def test_a_straight_constant_speed_walk_has_zero_error() -> None:
    track = torch.stack(
        [torch.arange(20.0, dtype=torch.float64) * 0.4, torch.zeros(20, dtype=torch.float64)],
        dim=-1,
    )[None]
    pred = constant_velocity(track[:, :8], future_steps=12)
    assert float(min_fde(pred, track[:, 8:])) == pytest.approx(0.0, abs=1e-6)


def test_an_invalid_last_step_means_standing_still() -> None:
    history = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]]])
    valid = torch.tensor([[True, True, False]])
    pred = constant_velocity(history, 2, valid)
    assert (pred[0, 0] == history[0, -1]).all()


def test_load_fde_reads_text_and_npy_and_checks_the_count(tmp_path: Path) -> None:
    np.savetxt(tmp_path / "fde.txt", [0.5, 1.5, 2.5])
    np.save(tmp_path / "fde.npy", np.array([1.0, 2.0, 3.0]))
    assert load_fde(tmp_path / "fde.txt", 3).tolist() == [0.5, 1.5, 2.5]
    assert load_fde(tmp_path / "fde.npy", 3).tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="holds 3 values"):
        load_fde(tmp_path / "fde.txt", 4)
    np.savetxt(tmp_path / "bad.txt", [0.5, float("nan")])
    with pytest.raises(ValueError, match="finite"):
        load_fde(tmp_path / "bad.txt", 2)


@pytest.mark.parametrize(("shape", "steps"), [((2, 8), 3), ((2, 8, 2), 0), ((2, 0, 2), 3)])
def test_bad_input_raises(shape: tuple[int, ...], steps: int) -> None:
    with pytest.raises(ValueError):
        constant_velocity(torch.zeros(shape), steps)
