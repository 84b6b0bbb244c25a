r"""The long-tail evaluation report of the SAIL example (SAIL §4: Tables 2–6, Figs. 4 and 7).

A run's predictions on an evaluation set are stored once as a `RunPredictions`
(``predictions.pt``); `compute_tables` turns one or more runs on the same samples into the
paper's tables, models side by side, and `write_report` writes them as Markdown
(``report.md``), tidy CSV (``tables/*.csv``) and plots (``plots/*.png``). The sections:

* **Overall** (Table 6): minADE_k and minFDE_k of the k most probable modes (k = 1, 5, 10,
  capped at K) and the miss rate MR_k at 2 m, with the final-step criterion (the paper's and
  Argoverse's MR) and the any-step criterion (nuScenes' ``MissRateTopK``).
* **By prediction error** (Table 2): minADE/minFDE of all K modes over Top 1–5 % / Rest / All,
  the samples ranked by $y_e$, the baseline's per-sample minFDE; ``error_vs_tail.png`` sweeps
  the tail size from 1 to 100 %.
* **By collision risk** (Table 3): the same per horizon, ranked by $y_r$ (inverse TTC);
  ``risk_horizon_heatmap.png`` (Fig. 4) shows one run's errors or the first run minus the
  second.
* **By driving state** (Table 4): per horizon, per `StateCategory` present, and All.
* **Worst cases** (Table 5): each model's Top 1–5 % by its own minFDE_5 (the model-agnostic
  protocol); ``worst_cases.png`` draws the scenes where the first run's minFDE is largest.
* **EFC stability** (Fig. 7): ``efc_stability.png``, the ARI between consecutive clusterings.

``python -m examples.sail.report RUN_OR_FILE [RUN_OR_FILE ...] --out DIR [--title T]``
compares runs, e.g. full SAIL against an ablation or against constant velocity.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from longtail_contrast.attributes.categories import StateCategory
from longtail_contrast.metrics import (
    category_table,
    format_table,
    long_tail_table,
    min_ade,
    min_fde,
    miss_rate,
    worst_case_table,
)

from .losses import best_mode

__all__ = ["RunPredictions", "compute_tables", "horizon_steps", "main", "write_report"]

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


def horizon_steps(dt: float, steps: int) -> list[tuple[float, int]]:
    """The horizons of the per-horizon tables: whole seconds, and the final step.

    Parameters
    ----------
    dt : float
        Seconds between steps.
    steps : int
        T, the number of predicted steps.

    Returns
    -------
    list[tuple[float, int]]
        ``(seconds, step count)`` of every step whose time is a whole second, then the final
        step if it is not one of them: nuScenes (0.5 s, 12) gives 1, 2, …, 6 s; ETH/UCY
        (0.4 s, 12) gives 2.0 s at 5, 4.0 s at 10 and 4.8 s at 12.
    """
    dt, steps = float(dt), int(steps)
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number > 0, got {dt}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    horizons = []
    for step in range(1, steps + 1):
        seconds = step * dt
        # 5 × 0.4 is 2.0000000000000004 in floating point
        if round(seconds) >= 1 and math.isclose(seconds, round(seconds), abs_tol=1e-6):
            horizons.append((float(round(seconds)), step))
    if not horizons or horizons[-1][1] != steps:
        horizons.append((round(steps * dt, 6), steps))
    return horizons


def compute_tables(
    runs: Sequence[RunPredictions], error_horizon: float | None = None
) -> dict[str, Any]:
    """All of the report's tables, the models side by side.

    Parameters
    ----------
    runs : Sequence[RunPredictions]
        One or more runs on the same samples: equal tokens, dt, T, ground truth and
        attributes (the tails are those of the first run's ``error_rank`` and
        ``collision_risk``); names must be distinct.
    error_horizon : float, optional
        Seconds of prediction that Table 2 (``by_error`` and ``error_curve``) evaluates: the
        paper uses 2 s on nuScenes and the full 4.8 s on ETH/UCY. ``None``: the full horizon.
        Must be a whole number of steps, at most ``T * dt``.

    Returns
    -------
    dict[str, Any]
        Plain dicts and lists (``table[subset][metric]`` as `long_tail_table` gives, with a
        ``"count"`` per subset, and only the count for an empty subset):

        * ``"models"``: the names; ``"modes"``: name → K; ``"dt"``, ``"steps"`` (T),
          ``"num_samples"`` (N), ``"num_evaluated"`` (samples with a valid future step);
        * ``"horizons"``: label (``"1 s"``, ``"4.8 s"``) → step count, from `horizon_steps`;
        * ``"overall"`` (Table 6): name → ``{"minADE_k", "minFDE_k", "MR_k_final",
          "MR_k_any", "count"}`` for k in 1, 5, 10 capped at K;
        * ``"mode_ranking"``: name → ``{"cross_entropy", "best_first", "count"}`` for the runs
          with K > 1 (`_mode_ranking`);
        * ``"by_error"`` (Table 2): name → table over Top 1–5 % / Rest / All by ``error_rank``
          (all K modes, over the first ``error_steps`` steps);
        * ``"error_steps"``, ``"error_horizon"``: that horizon as steps and its label;
        * ``"by_risk"`` (Table 3): horizon label → name → table by ``collision_risk`` over the
          first steps of the horizon;
        * ``"by_category"`` (Table 4): horizon label → name → category → metrics, for every
          category present among the evaluated samples (count 0 at a horizon without it),
          and ``"All"``;
        * ``"worst_case"`` (Table 5): name → Top 1–5 % / All by its own minFDE_k, metrics of
          its k most probable modes; ``"worst_case_k"``: name → k = min(5, K);
        * ``"error_curve"``: name → ``"Top p%"`` → mean minFDE by ``error_rank``, p = 1…100.
    """
    runs = _check_comparable(runs)
    first = runs[0]
    steps = first.future.shape[1]
    evaluated = first.future_valid.any(dim=1)
    horizons = {f"{seconds:g} s": count for seconds, count in horizon_steps(first.dt, steps)}
    full = {run.name: _errors(run, steps) for run in runs}
    error_steps = _error_steps(error_horizon, first.dt, steps)
    table2 = {run.name: _errors(run, error_steps) for run in runs}
    table2_valid = first.future_valid[:, :error_steps].any(dim=1)

    by_risk: dict[str, dict[str, Table]] = {}
    by_category: dict[str, dict[str, Table]] = {}
    present = list(category_table(full[first.name], first.categories, evaluated))
    for label, count in horizons.items():
        valid = first.future_valid[:, :count].any(dim=1)
        by_risk[label], by_category[label] = {}, {}
        for run in runs:
            errors = _errors(run, count)
            by_risk[label][run.name] = long_tail_table(
                errors, first.collision_risk, PERCENTS, valid
            )
            found = category_table(errors, first.categories, valid)
            by_category[label][run.name] = {
                name: found.get(name, {"count": 0.0}) for name in present
            } | {"All": _means(errors, valid)}

    worst_k = {run.name: min(WORST_CASE_K, run.num_modes) for run in runs}
    worst = worst_case_table(
        {run.name: _errors(run, steps, worst_k[run.name]) for run in runs},
        "minFDE",
        PERCENTS,
        evaluated,
    )
    curves = {
        name: long_tail_table(
            {"minFDE": errors["minFDE"]}, first.error_rank, CURVE_PERCENTS, table2_valid
        )
        for name, errors in table2.items()
    }
    return {
        "models": [run.name for run in runs],
        "modes": {run.name: run.num_modes for run in runs},
        "dt": first.dt,
        "steps": steps,
        "num_samples": len(first.tokens),
        "num_evaluated": int(evaluated.sum()),
        "horizons": horizons,
        "overall": {run.name: _overall(run, evaluated) for run in runs},
        "mode_ranking": {
            run.name: _mode_ranking(run, evaluated) for run in runs if run.num_modes > 1
        },
        "error_steps": error_steps,
        "error_horizon": f"{round(error_steps * first.dt, 6):g} s",
        "by_error": {
            name: long_tail_table(errors, first.error_rank, PERCENTS, table2_valid)
            for name, errors in table2.items()
        },
        "by_risk": by_risk,
        "by_category": by_category,
        # Table 5 has no Rest: outside a model's own worst cases it says little
        "worst_case": {
            name: {subset: row for subset, row in table.items() if subset != "Rest"}
            for name, table in worst.items()
        },
        "worst_case_k": worst_k,
        "error_curve": {
            name: {subset: row for subset, row in table.items() if subset.startswith("Top")}
            for name, table in curves.items()
        },
    }


def _error_steps(error_horizon: float | None, dt: float, steps: int) -> int:
    """The step count of Table 2's horizon (see `compute_tables`)."""
    if error_horizon is None:
        return steps
    count = round(float(error_horizon) / dt)
    if not (1 <= count <= steps and math.isclose(count * dt, float(error_horizon))):
        raise ValueError(
            f"error_horizon must be a whole number of {dt:g} s steps in (0, {steps * dt:g}] s, "
            f"got {error_horizon}"
        )
    return count


def _check_comparable(runs: Sequence[RunPredictions]) -> list[RunPredictions]:
    """The runs as a list; raise unless they describe the same samples."""
    runs = list(runs)
    if not runs:
        raise ValueError("runs must hold at least one RunPredictions")
    for run in runs:
        if not isinstance(run, RunPredictions):
            raise ValueError(f"runs must be RunPredictions, got {type(run).__name__}")
    names = [run.name for run in runs]
    if len(set(names)) != len(names):
        raise ValueError(f"run names must be distinct, got {names}")
    first = runs[0]
    if not bool(first.future_valid.any()):
        raise ValueError(f"run {first.name!r} has no valid future step to evaluate")
    for run in runs[1:]:
        where = f"run {run.name!r} and run {first.name!r}"
        if run.tokens != first.tokens:
            raise ValueError(f"{where} hold different samples (tokens or their order differ)")
        if not math.isclose(run.dt, first.dt, rel_tol=1e-9):
            raise ValueError(f"{where} have different dt: {run.dt} and {first.dt}")
        if run.future.shape[1] != first.future.shape[1]:
            raise ValueError(
                f"{where} predict different horizons: T = {run.future.shape[1]} and "
                f"{first.future.shape[1]}"
            )
        if not torch.equal(run.future_valid, first.future_valid) or not _close(
            run.future, first.future
        ):
            raise ValueError(f"{where} have different ground truth")
        for field in ("error_rank", "collision_risk"):
            if not _close(getattr(run, field), getattr(first, field)):
                raise ValueError(f"{where} have different {field}, so different tails")
        if not torch.equal(run.categories, first.categories):
            raise ValueError(f"{where} have different categories")
    return runs


def _close(a: Tensor, b: Tensor) -> bool:
    """Equal up to float32 rounding (one run may have been saved in float32, one in float64)."""
    return bool(torch.allclose(a.double(), b.double(), rtol=1e-5, atol=1e-6))


def _errors(run: RunPredictions, steps: int, k: int | None = None) -> dict[str, Tensor]:
    """Per-sample minADE/minFDE ``(N,)`` over the first ``steps`` steps, k most probable modes."""
    arguments = (
        run.positions[:, :, :steps],
        run.future[:, :steps],
        run.future_valid[:, :steps],
        run.probs,
        k,
    )
    return {"minADE": min_ade(*arguments), "minFDE": min_fde(*arguments)}


def _overall(run: RunPredictions, evaluated: Tensor) -> dict[str, float]:
    """Table 6's row of a run: minADE_k, minFDE_k and both MR_k, k in 1, 5, 10 capped at K."""
    steps = run.future.shape[1]
    metrics: dict[str, Tensor] = {}
    for k in sorted({min(k, run.num_modes) for k in OVERALL_KS}):
        errors = _errors(run, steps, k)
        metrics[f"minADE_{k}"], metrics[f"minFDE_{k}"] = errors["minADE"], errors["minFDE"]
        for criterion in ("final", "any"):
            metrics[f"MR_{k}_{criterion}"] = miss_rate(
                run.positions, run.future, run.future_valid, run.probs, k, MISS_THRESHOLD, criterion
            )
    return _means(metrics, evaluated)


def _mode_ranking(run: RunPredictions, evaluated: Tensor) -> dict[str, float]:
    r"""How the probabilities rank the modes: the mean cross-entropy $-\log \pi^{k^*}$ at the
    best mode $k^*$ (lowest ADE, as $L_{cls}$ defines it; $\log K$ for uniform
    probabilities) and the share of samples whose best mode is the most probable (1/K by
    chance; ties go to the lowest index)."""
    best = best_mode(run.positions, run.future, run.future_valid)
    chosen = run.probs.double()[torch.arange(len(best)), best]
    metrics = {
        "cross_entropy": -chosen.clamp(min=torch.finfo(torch.float64).tiny).log(),
        "best_first": (run.probs.argmax(dim=1) == best).double(),
    }
    return _means(metrics, evaluated)


def _means(metrics: Mapping[str, Tensor], mask: Tensor) -> dict[str, float]:
    """Means over ``mask`` and its ``"count"``; an empty mask gives only the count."""
    count = int(mask.sum())
    row = {name: float(values[mask].double().mean()) for name, values in metrics.items()}
    return (row if count else {}) | {"count": float(count)}


def write_report(
    out: str | Path,
    runs: Sequence[RunPredictions],
    title: str,
    error_horizon: float | None = None,
) -> Path:
    """Write the report: ``report.md``, ``tables/*.csv`` and ``plots/*.png`` under ``out``.

    Parameters
    ----------
    out : str or Path
        The report folder (created).
    runs : Sequence[RunPredictions]
        As in `compute_tables`; the first run is the one the heatmap and the worst scenes
        are about (put SAIL first, the baseline second).
    title : str
        The report's heading.
    error_horizon : float, optional
        Table 2's horizon in seconds (see `compute_tables`).

    Returns
    -------
    Path
        ``out/report.md``.
    """
    runs = list(runs)
    tables = compute_tables(runs, error_horizon)
    out = Path(out)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    _write_csvs(out / "tables", tables)
    plots = {
        "error_vs_tail": _plot_error_vs_tail(out / "plots" / "error_vs_tail.png", tables),
        "efc_stability": _plot_stability(out / "plots" / "efc_stability.png", runs),
        "risk_horizon_heatmap": _plot_risk_heatmap(
            out / "plots" / "risk_horizon_heatmap.png", tables
        ),
        "worst_cases": _plot_worst_cases(out / "plots" / "worst_cases.png", runs[0]),
    }
    path = out / "report.md"
    path.write_text(_markdown(title, tables, plots), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------- Markdown


def _markdown(title: str, tables: Mapping[str, Any], plots: Mapping[str, Path | None]) -> str:
    """The report's text: one section per table, each with how to read it and its sizes."""
    models = tables["models"]
    modes = ", ".join(f"{_escape(name)} K = {tables['modes'][name]}" for name in models)
    horizons = ", ".join(f"{label} ({count} steps)" for label, count in tables["horizons"].items())
    first = _escape(models[0])
    heatmap = (
        f"{first} minus {_escape(models[1])}: negative cells are where {first} is better."
        if len(models) > 1
        else f"{first}'s errors (a single run)."
    )
    worst_k = ", ".join(f"{_escape(name)} k = {k}" for name, k in tables["worst_case_k"].items())
    sections = [
        f"# {title}",
        f"Models: {modes}. Samples: {tables['num_samples']}, of which "
        f"{tables['num_evaluated']} have a valid future step; dt = {tables['dt']:g} s, "
        f"T = {tables['steps']} steps. Errors are in metres; cells read minADE/minFDE.",
        "## Overall (Table 6)",
        f"minADE_k and minFDE_k use the k most probable modes (k = 1, 5, 10, capped at K); MR_k "
        f"is the share of samples whose k most probable modes all miss by more than "
        f"{MISS_THRESHOLD:g} m, at the final step (`final`, the paper's MR) or at any step "
        f"(`any`, nuScenes' MissRateTopK). Lower is better; `-` marks a k beyond a model's K.",
        _overall_markdown(tables["overall"]),
        *_ranking_markdown(tables["mode_ranking"], tables["modes"]),
        "## By prediction error (Table 2)",
        f"The samples ranked by y_e, the baseline's per-sample minFDE: Top p % are the p % the "
        f"baseline predicts worst, Rest the others. minADE/minFDE of all K modes over the first "
        f"{tables['error_horizon']} of prediction (the paper: 2 s on nuScenes, the full 4.8 s on "
        f"ETH/UCY). A model that handles the long tail keeps the Top columns low, not "
        f"only All. The plot sweeps the tail size from 1 % to 100 % (= All).",
        _sizes(next(iter(tables["by_error"].values()))),
        _format({name: tables["by_error"][name] for name in models}),
        _image(plots["error_vs_tail"], "mean minFDE over the top p % by prediction error"),
        "## By collision risk, per horizon (Table 3)",
        f"The samples ranked by y_r (inverse time-to-collision): Top p % are the most "
        f"safety-critical. Each horizon evaluates the first steps only (horizons: {horizons}); "
        f"a sample without a valid step up to a horizon is left out there, so sizes may differ "
        f"per horizon. The heatmap (Fig. 4) shows {heatmap}",
        _counts(tables["by_risk"]),
        _horizon_markdown(tables["by_risk"]),
        _image(plots["risk_horizon_heatmap"], "risk level by horizon heatmap"),
        "## By driving state, per horizon (Table 4)",
        "minADE/minFDE of all K modes per state category of the sample's trajectory "
        "(categories without samples are left out; `-` where a category has no sample valid "
        "at a horizon) and over all samples.",
        _counts(tables["by_category"]),
        _horizon_markdown(tables["by_category"]),
        "## Worst cases per model (Table 5)",
        f"The model-agnostic protocol: each model's samples ranked by its own minFDE_k, so the "
        f"Top p % are that model's own worst p %; cells are minADE_k/minFDE_k of its k most "
        f"probable modes ({worst_k}). This does not depend on a baseline. The figure shows the "
        f"{WORST_SCENES} scenes where {first}'s minFDE (all K modes) is largest: history (blue), "
        f"ground truth (green), the {DRAWN_MODES} most probable modes (red, opacity by "
        f"probability), neighbours' observed tracks (grey), in the agent frame.",
        _sizes(next(iter(tables["worst_case"].values()))),
        _format({name: tables["worst_case"][name] for name in models}),
        _image(plots["worst_cases"], f"worst scenes of {first}"),
        "## EFC stability (Fig. 7)",
    ]
    if plots["efc_stability"] is None:
        sections.append(
            "No run has EFC stability records, so `plots/efc_stability.png` is not drawn."
        )
    else:
        sections += [
            "The adjusted Rand index between the pseudo-labels of consecutive EFC clusterings; "
            "it should rise after the warm-up and stay high (stable supervision for FDCL).",
            _image(plots["efc_stability"], "EFC ARI over epochs"),
        ]
    return "\n\n".join(sections) + "\n"


def _escape(name: str) -> str:
    """A model name safe inside a Markdown table."""
    return name.replace("|", "\\|")


def _format(rows: Mapping[str, Table]) -> str:
    """`format_table` with escaped model names."""
    return format_table({_escape(name): table for name, table in rows.items()})


def _horizon_markdown(per_horizon: Mapping[str, Mapping[str, Table]]) -> str:
    """Tables 3/4's layout: a Horizon column before the Model column, one row per pair."""
    rows = {
        f"{label} | {_escape(name)}": table
        for label, models in per_horizon.items()
        for name, table in models.items()
    }
    header, rule, *body = format_table(rows).split("\n")
    return "\n".join(["| Horizon " + header, "| --- " + rule, *body])


def _overall_markdown(overall: Mapping[str, Mapping[str, float]]) -> str:
    """Table 6's layout: one row per model, one column per metric."""
    ks = sorted({int(key.split("_")[1]) for row in overall.values() for key in row if "_" in key})
    columns = [f"{metric}_{k}" for metric in ERRORS for k in ks]
    columns += [f"MR_{k}_{criterion}" for k in ks for criterion in ("final", "any")]
    lines = [
        "| Model | N | " + " | ".join(columns) + " |",
        "| --- | --- | " + " | ".join("---" for _ in columns) + " |",
    ]
    for name, row in overall.items():
        cells = [f"{row[column]:.2f}" if column in row else "-" for column in columns]
        lines.append(f"| {_escape(name)} | {int(row['count'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _ranking_markdown(
    ranking: Mapping[str, Mapping[str, float]], modes: Mapping[str, int]
) -> list[str]:
    """The mode-probability table and its explanation; nothing without a run of K > 1."""
    if not ranking:
        return []
    lines = [
        "| Model | K | cross-entropy at the best mode | log K | best mode most probable | chance |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, row in ranking.items():
        k = modes[name]
        cells = [
            f"{row[key]:.3f}" if key in row else "-" for key in ("cross_entropy", "best_first")
        ]
        lines.append(
            f"| {_escape(name)} | {k} | {cells[0]} | {math.log(k):.3f} | {cells[1]} | {1 / k:.3f} |"
        )
    return [
        "How well the probabilities rank the modes: the cross-entropy -log π at the best mode "
        "(the mode of lowest ADE, the one L_cls trains; log K for uniform probabilities) and "
        "the share of samples whose best mode is the most probable (1/K by chance).",
        "\n".join(lines),
    ]


def _sizes(table: Table) -> str:
    """One line with the size of each subset."""
    return "Samples per subset: " + ", ".join(
        f"{subset} {int(row['count'])}" for subset, row in table.items()
    )


def _counts(per_horizon: Mapping[str, Mapping[str, Table]]) -> str:
    """A Markdown table of the subset sizes per horizon (equal for every model)."""
    tables = {label: next(iter(models.values())) for label, models in per_horizon.items()}
    columns = list(next(iter(tables.values())))
    lines = [
        "| Samples | " + " | ".join(columns) + " |",
        "| --- | " + " | ".join("---" for _ in columns) + " |",
    ]
    for label, table in tables.items():
        lines.append(
            f"| {label} | " + " | ".join(str(int(table[c]["count"])) for c in columns) + " |"
        )
    return "\n".join(lines)


def _image(path: Path, alt: str) -> str:
    """A Markdown image link relative to report.md."""
    return f"![{alt}](plots/{path.name})"


# ---------------------------------------------------------------------------- CSV


def _write_csvs(folder: Path, tables: Mapping[str, Any]) -> None:
    """One tidy CSV per table; an empty subset gives an empty value with count 0."""
    modes, worst_k = tables["modes"], tables["worst_case_k"]
    overall = (
        {
            "model": name,
            "metric": metric,
            "k": int(metric.split("_")[1]),
            "value": value,
            "count": int(row["count"]),
        }
        for name, row in tables["overall"].items()
        for metric, value in row.items()
        if metric != "count"
    )
    _write_csv(folder / "overall.csv", overall)
    if tables["mode_ranking"]:
        _write_csv(
            folder / "mode_ranking.csv",
            (
                {"model": name, "K": modes[name]} | row | {"count": int(row["count"])}
                for name, row in tables["mode_ranking"].items()
            ),
        )
    _write_csv(folder / "by_error.csv", _tidy(tables["by_error"], modes, "subset", ERRORS))
    for table, column in (("by_risk", "subset"), ("by_category", "category")):
        rows = (
            {"horizon_s": label.removesuffix(" s"), "steps": tables["horizons"][label]} | row
            for label, models in tables[table].items()
            for row in _tidy(models, modes, column, ERRORS)
        )
        _write_csv(folder / f"{table}.csv", rows)
    _write_csv(folder / "worst_case.csv", _tidy(tables["worst_case"], worst_k, "subset", ERRORS))
    curve = (
        {
            "model": name,
            "top_percent": percent,
            "metric": "minFDE",
            "k": modes[name],
            "value": table[f"Top {percent}%"].get("minFDE", ""),
            "count": int(table[f"Top {percent}%"]["count"]),
        }
        for name, table in tables["error_curve"].items()
        for percent in CURVE_PERCENTS
    )
    _write_csv(folder / "error_curve.csv", curve)


def _tidy(
    per_model: Mapping[str, Table], ks: Mapping[str, int], column: str, metrics: Sequence[str]
) -> Iterator[dict[str, Any]]:
    """Rows model × subset × metric of ``table[model][subset][metric]``."""
    for name, table in per_model.items():
        for subset, row in table.items():
            for metric in metrics:
                yield {
                    "model": name,
                    column: subset,
                    "metric": metric,
                    "k": ks[name],
                    "value": row.get(metric, ""),
                    "count": int(row["count"]),
                }


def _write_csv(path: Path, rows: Iterator[dict[str, Any]]) -> None:
    """Write dict rows, the columns in the first row's order (repr of floats round-trips)."""
    rows = list(rows)
    with path.open("w", newline="", encoding="utf-8") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


# ---------------------------------------------------------------------------- plots


def _figure(width: float, height: float) -> Any:
    """A figure on the Agg canvas, without pyplot: nothing global is opened, nothing to close."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("the report's plots need matplotlib: pip install matplotlib") from error
    figure = Figure(figsize=(width, height))
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Any, path: Path) -> Path:
    """Write the PNG and free the figure's artists (a pyplot-free figure needs no close)."""
    figure.savefig(path, dpi=120, bbox_inches="tight")
    figure.clear()
    return path


def _plot_error_vs_tail(path: Path, tables: Mapping[str, Any]) -> Path:
    """Mean minFDE over the top p % by y_e against p (log axis), one line per model."""
    figure = _figure(6, 4)
    ax = figure.add_subplot()
    for name, curve in tables["error_curve"].items():
        points = [
            (percent, curve[f"Top {percent}%"]["minFDE"])
            for percent in CURVE_PERCENTS
            if "minFDE" in curve[f"Top {percent}%"]
        ]
        if points:
            ax.plot(*zip(*points, strict=True), label=name)
    ax.set_xscale("log")
    ax.set_xlabel("top p % of samples by prediction error y_e")
    ax.set_ylabel("mean minFDE (m)")
    ax.set_title("Error on the prediction-error tail")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    return _save(figure, path)


def _plot_stability(path: Path, runs: Sequence[RunPredictions]) -> Path | None:
    """The EFC ARI over epochs of every run with records (the paper's Fig. 7); None if none."""
    recorded = [run for run in runs if run.stability]
    if not recorded:
        return None
    figure = _figure(6, 3.5)
    ax = figure.add_subplot()
    for run in recorded:
        epochs, aris = zip(*run.stability, strict=True)
        ax.plot(epochs, aris, marker="o", label=run.name)
    ax.set_xlabel("epoch")
    ax.set_ylabel("ARI with the previous clustering")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("EFC pseudo-label stability")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(figure, path)


def _plot_risk_heatmap(path: Path, tables: Mapping[str, Any]) -> Path:
    """Fig. 4: horizon × risk level of minADE and minFDE; first run minus second with two."""
    import matplotlib  # _figure has checked that it is there

    models, by_risk = tables["models"], tables["by_risk"]
    labels = list(by_risk)
    subsets = list(by_risk[labels[0]][models[0]])

    def grid(name: str, metric: str) -> np.ndarray:
        return np.array(
            [
                [by_risk[label][name][subset].get(metric, np.nan) for subset in subsets]
                for label in labels
            ]
        )

    compare = len(models) > 1
    spec = "+.2f" if compare else ".2f"  # a difference shows its sign
    figure = _figure(1.6 * len(subsets) + 3, 0.5 * len(labels) + 2)
    for ax, metric in zip(figure.subplots(1, 2, squeeze=False)[0], ERRORS, strict=True):
        values = grid(models[0], metric)
        if compare:
            values = values - grid(models[1], metric)
        finite = values[np.isfinite(values)]
        if compare:
            # symmetric limits centre the diverging map on 0 (no difference)
            limit = max(float(np.abs(finite).max()) if finite.size else 0.0, 1e-9)
            cmap, vmin, vmax = matplotlib.colormaps["RdBu_r"], -limit, limit
        else:
            cmap = matplotlib.colormaps["viridis"]
            vmin = float(finite.min()) if finite.size else 0.0
            vmax = float(finite.max()) if finite.size else 1.0
        image = ax.imshow(
            np.ma.masked_invalid(values), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto"
        )
        for row, column in np.ndindex(values.shape):
            value = values[row, column]
            if not np.isfinite(value):
                ax.text(column, row, "-", ha="center", va="center", fontsize=8)
                continue
            red, green, blue, _ = cmap(image.norm(value))
            dark = 0.299 * red + 0.587 * green + 0.114 * blue < 0.5  # keep the label readable
            ax.text(
                column,
                row,
                f"{value:{spec}}",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if dark else "black",
            )
        ax.set_xticks(range(len(subsets)), subsets)
        ax.set_yticks(range(len(labels)), labels)
        ax.set_xlabel("collision-risk level")
        ax.set_ylabel("horizon")
        ax.set_title(
            f"{metric}: {models[0]} − {models[1]} (negative = {models[0]} better)"
            if compare
            else f"{metric} of {models[0]}",
            fontsize=9,
        )
        figure.colorbar(image, ax=ax, label="m")
    return _save(figure, path)


def _plot_worst_cases(path: Path, run: RunPredictions) -> Path:
    """The scenes where ``run``'s minFDE is largest, in the agent frame."""
    fde = _errors(run, run.future.shape[1])["minFDE"]
    evaluated = run.future_valid.any(dim=1)
    ranked = torch.where(evaluated, fde.double(), -math.inf)
    order = torch.sort(ranked, descending=True, stable=True).indices
    scenes = order[: min(WORST_SCENES, int(evaluated.sum()))].tolist()
    columns = max(1, min(3, len(scenes)))
    rows = max(1, math.ceil(len(scenes) / columns))
    figure = _figure(4 * columns, 4 * rows)
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    for ax, index in zip(axes, scenes, strict=False):
        for track, valid in zip(run.neighbours[index], run.neighbours_valid[index], strict=True):
            if bool(valid.any()):
                ax.plot(*_xy(track[valid]), color="0.6", lw=1, marker=".", ms=2)
        probs = run.probs[index]
        top = probs.topk(min(DRAWN_MODES, run.num_modes))
        for rank, (p, mode) in enumerate(zip(top.values, top.indices, strict=True)):
            ax.plot(
                *_xy(run.positions[index, mode]),
                color="tab:red",
                alpha=0.25 + 0.75 * float(p / top.values[0]),
                lw=2 if rank == 0 else 1,
                label="modes (by probability)" if rank == 0 else None,
            )
        history = run.history[index][run.history_valid[index]]
        future = run.future[index][run.future_valid[index]]
        ax.plot(*_xy(history), color="tab:blue", marker=".", label="history")
        ax.plot(*_xy(future), color="tab:green", marker=".", label="ground truth")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_title(f"{_short(run.tokens[index])}\nminFDE {float(fde[index]):.2f} m", fontsize=8)
    for ax in axes[len(scenes) :]:
        ax.set_axis_off()
    if scenes:
        axes[0].legend(fontsize=7)
    figure.suptitle(f"Worst scenes of {run.name} (agent frame, metres)")
    return _save(figure, path)


def _short(token: str, keep: int = 24) -> str:
    """A token short enough for a subplot title: its start and end (nuScenes ids are 65 chars)."""
    return token if len(token) <= keep else f"{token[: keep // 2]}…{token[-keep // 2 :]}"


def _xy(points: Tensor) -> tuple[np.ndarray, np.ndarray]:
    """``(M, 2)`` points as the x and y arrays matplotlib draws."""
    array = points.double().numpy()
    return array[:, 0], array[:, 1]


# ---------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> None:
    """Compare saved runs: ``RUN_OR_FILE [RUN_OR_FILE ...] --out DIR [--title T]``."""
    parser = argparse.ArgumentParser(
        prog="python -m examples.sail.report",
        description="Write the long-tail evaluation report of one or more runs side by side.",
    )
    parser.add_argument(
        "runs",
        nargs="+",
        type=Path,
        metavar="RUN_OR_FILE",
        help=f"a {PREDICTIONS} file or a run folder holding one; the first is compared to the rest",
    )
    parser.add_argument("--out", type=Path, required=True, help="the report folder")
    parser.add_argument("--title", default="SAIL long-tail evaluation")
    parser.add_argument(
        "--error-horizon",
        type=float,
        default=None,
        help="seconds that the prediction-error table evaluates (default: the full horizon)",
    )
    args = parser.parse_args(argv)
    paths = [run / PREDICTIONS if run.is_dir() else run for run in args.runs]
    for path in paths:
        if not path.is_file():
            parser.error(f"{path} does not exist")
    try:
        runs = [RunPredictions.load(path) for path in paths]
        report = write_report(args.out, runs, args.title, args.error_horizon)
    except ValueError as error:
        parser.error(str(error))
    print(report)


if __name__ == "__main__":
    main()
