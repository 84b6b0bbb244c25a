"""Reference predictions for the long-tail subsets: the prediction error $y_e$ needs a model.

The paper stratifies samples by a baseline's FDE. `constant_velocity` (the library's) is the
built-in baseline; `load_fde` reads any other model's per-sample minFDE from a file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from longtail_contrast.attributes import constant_velocity

__all__ = ["constant_velocity", "load_fde"]


def load_fde(path: str | Path, num_samples: int) -> Tensor:
    """Per-sample minFDE of another model: a text or ``.npy`` file of ``num_samples`` numbers.

    Sample ``i`` of the file must be window ``i`` of the evaluated split, in the source's order.
    """
    path = Path(path)
    values = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, ndmin=1)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.shape[0] != num_samples:
        raise ValueError(f"{path} holds {values.shape[0]} values, the split has {num_samples}")
    if not np.isfinite(values).all() or (values < 0).any():
        raise ValueError(f"{path} must hold finite non-negative errors")
    return torch.from_numpy(values)
