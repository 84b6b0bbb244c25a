"""One run's predictions on an evaluation set (`RunPredictions`, ``predictions.pt``) and
the report's constants."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from longtail_contrast.attributes.categories import StateCategory

PREDICTIONS = "predictions.pt"
PERCENTS = (1, 2, 3, 4, 5)
CURVE_PERCENTS = tuple(range(1, 101))
OVERALL_KS = (1, 5, 10)
WORST_CASE_K = 5
MISS_THRESHOLD = 2.0
WORST_SCENES = 6
DRAWN_MODES = 5
PROBABILITY_TOLERANCE = 1e-4
FORMAT_VERSION = 1
ERRORS = ("minADE", "minFDE")

_TENSORS = (
    "positions",
    "probs",
    "future",
    "future_valid",
    "history",
    "history_valid",
    "neighbours",
    "neighbours_valid",
    "error_rank",
    "collision_risk",
    "categories",
)
_CATEGORY_VALUES = frozenset(int(category) for category in StateCategory)

Table = dict[str, dict[str, float]]  # subset -> metric (and "count") -> value


@dataclass(frozen=True)
class RunPredictions:
    """One model's predictions on one evaluation set: everything the report needs.

    Attributes
    ----------
    name : str
        The model's name in the tables.
    positions : Tensor
        ``(N, K, T, 2)`` predicted positions in the agent frame (+x forward), metres.
    probs : Tensor
        ``(N, K)`` mode probabilities; each row sums to 1.
    future : Tensor
        ``(N, T, 2)`` ground truth in the agent frame.
    future_valid : Tensor
        ``(N, T)`` bool; a sample without a valid step up to a horizon is left out there.
    history : Tensor
        ``(N, T_h, 2)`` observed target positions (drawn in ``worst_cases.png``).
    history_valid : Tensor
        ``(N, T_h)`` bool.
    neighbours : Tensor
        ``(N, A, T_h, 2)`` observed neighbour positions (drawn); ``A`` may be 0.
    neighbours_valid : Tensor
        ``(N, A, T_h)`` bool.
    error_rank : Tensor
        ``(N,)`` $y_e$: the baseline's per-sample minFDE, which defines the tails by prediction
        error (the same for every run of a comparison).
    collision_risk : Tensor
        ``(N,)`` $y_r$, inverse time-to-collision in 1/s.
    categories : Tensor
        ``(N,)`` int64 `StateCategory` values.
    dt : float
        Seconds between steps (0.5 nuScenes, 0.4 ETH/UCY).
    tokens : tuple[str, ...]
        ``N`` distinct sample ids, in the same order in every run of a comparison.
    stability : tuple[tuple[int, float], ...]
        EFC ``(epoch, ARI)`` records; empty for runs without EFC (e.g. constant velocity).

    Every tensor must be finite (fill invalid steps with zeros, not NaN); tensors are detached
    and moved to the CPU, so the outputs of a GPU evaluation can be passed as they are.
    """

    name: str
    positions: Tensor
    probs: Tensor
    future: Tensor
    future_valid: Tensor
    history: Tensor
    history_valid: Tensor
    neighbours: Tensor
    neighbours_valid: Tensor
    error_rank: Tensor
    collision_risk: Tensor
    categories: Tensor
    dt: float
    tokens: tuple[str, ...]
    stability: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        for field in _TENSORS:
            value = getattr(self, field)
            if not isinstance(value, Tensor):
                raise ValueError(f"{field} must be a torch.Tensor, got {type(value).__name__}")
            object.__setattr__(self, field, value.detach().cpu())
        positions, history, neighbours = self.positions, self.history, self.neighbours
        if positions.dim() != 4 or positions.shape[-1] != 2 or 0 in positions.shape[:3]:
            raise ValueError(
                f"positions must be (N, K, T, 2) with N, K, T >= 1, got {tuple(positions.shape)}"
            )
        n, modes, steps, _ = positions.shape
        if history.dim() != 3 or history.shape[1] == 0:
            raise ValueError(f"history must be (N, T_h >= 1, 2), got {tuple(history.shape)}")
        if neighbours.dim() != 4:
            raise ValueError(f"neighbours must be (N, A, T_h, 2), got {tuple(neighbours.shape)}")
        observed, others = history.shape[1], neighbours.shape[1]
        expected = {
            "positions": ((n, modes, steps, 2), "(N, K, T, 2)", "float"),
            "probs": ((n, modes), "(N, K)", "float"),
            "future": ((n, steps, 2), "(N, T, 2)", "float"),
            "future_valid": ((n, steps), "(N, T)", "bool"),
            "history": ((n, observed, 2), "(N, T_h, 2)", "float"),
            "history_valid": ((n, observed), "(N, T_h)", "bool"),
            "neighbours": ((n, others, observed, 2), "(N, A, T_h, 2)", "float"),
            "neighbours_valid": ((n, others, observed), "(N, A, T_h)", "bool"),
            "error_rank": ((n,), "(N,)", "float"),
            "collision_risk": ((n,), "(N,)", "float"),
            "categories": ((n,), "(N,)", "int64"),
        }
        for field, (shape, layout, kind) in expected.items():
            _check_tensor(field, getattr(self, field), shape, layout, kind)
        if bool((self.probs < 0).any()):
            raise ValueError("probs must be non-negative")
        worst = float((self.probs.double().sum(dim=1) - 1).abs().max())
        if worst > PROBABILITY_TOLERANCE:
            raise ValueError(f"every row of probs must sum to 1, one is off by {worst:.3g}")
        unknown = set(self.categories.unique().tolist()) - _CATEGORY_VALUES
        if unknown:
            raise ValueError(f"categories must be StateCategory values, got {sorted(unknown)}")
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float)):
            raise ValueError(f"dt must be a number of seconds, got {self.dt!r}")
        if not math.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"dt must be a finite number > 0, got {self.dt}")
        object.__setattr__(self, "dt", float(self.dt))
        if isinstance(self.tokens, str):
            raise ValueError("tokens must be a sequence of sample ids, not one string")
        tokens = tuple(self.tokens)
        if len(tokens) != n or not all(isinstance(token, str) for token in tokens):
            raise ValueError(f"tokens must be {n} strings, one per sample, got {len(tokens)}")
        if len(set(tokens)) != n:
            raise ValueError("tokens must be distinct sample ids")
        object.__setattr__(self, "tokens", tokens)
        object.__setattr__(self, "stability", _check_stability(self.stability))

    @property
    def num_modes(self) -> int:
        """K, the number of predicted modes."""
        return self.positions.shape[1]

    def save(self, path: str | Path) -> None:
        """Write the run as a plain dict of tensors and Python values, atomically.

        Parameters
        ----------
        path : str or Path
            The file (conventionally ``RUN_FOLDER/predictions.pt``); `load` reads it back,
            and ``torch.load(path, weights_only=True)`` opens it.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state: dict[str, Any] = {field: getattr(self, field) for field in _TENSORS}
        state |= {
            "format": FORMAT_VERSION,
            "name": self.name,
            "dt": self.dt,
            "tokens": list(self.tokens),
            "stability": [[epoch, ari] for epoch, ari in self.stability],
        }
        temporary = path.with_name(f".{path.name}.tmp")
        torch.save(state, temporary)
        os.replace(temporary, path)

    @classmethod
    def load(cls, path: str | Path) -> RunPredictions:
        """Read a run written by `save` (with ``weights_only=True``: no code is unpickled).

        Parameters
        ----------
        path : str or Path
            The ``predictions.pt`` file.

        Returns
        -------
        RunPredictions
        """
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
        if not isinstance(state, dict) or state.get("format") != FORMAT_VERSION:
            raise ValueError(f"{path} is not a RunPredictions file (format {FORMAT_VERSION})")
        missing = [
            key for key in ("name", "dt", "tokens", "stability", *_TENSORS) if key not in state
        ]
        if missing:
            raise ValueError(f"{path} lacks {', '.join(missing)}")
        return cls(
            name=state["name"],
            dt=state["dt"],
            tokens=tuple(state["tokens"]),
            stability=tuple(tuple(record) for record in state["stability"]),
            **{field: state[field] for field in _TENSORS},
        )


def _check_tensor(name: str, x: Tensor, shape: tuple[int, ...], layout: str, kind: str) -> None:
    """Raise unless ``x`` has ``shape`` and is a finite float, a bool or an int64 tensor."""
    if tuple(x.shape) != shape:
        raise ValueError(f"{name} must be {layout} = {shape}, got {tuple(x.shape)}")
    if kind == "float":
        if not x.is_floating_point():
            raise ValueError(f"{name} must be a floating tensor, got {x.dtype}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name} contains NaN or inf (fill invalid entries with zeros)")
    elif kind == "bool" and x.dtype != torch.bool:
        raise ValueError(f"{name} must be a bool tensor, got {x.dtype}")
    elif kind == "int64" and x.dtype != torch.int64:
        raise ValueError(f"{name} must be an int64 tensor, got {x.dtype}")


def _check_stability(records: Sequence[Sequence[float]]) -> tuple[tuple[int, float], ...]:
    """The ``(epoch, ARI)`` records as a tuple of pairs; finite ARIs in [-1, 1]."""
    checked = []
    for record in records:
        if not isinstance(record, (tuple, list)) or len(record) != 2:
            raise ValueError(f"stability records must be (epoch, ARI) pairs, got {record!r}")
        epoch, ari = int(record[0]), float(record[1])
        if not -1 <= ari <= 1:  # also rejects NaN
            raise ValueError(f"an ARI must lie in [-1, 1], got {ari} at epoch {epoch}")
        checked.append((epoch, ari))
    return tuple(checked)
