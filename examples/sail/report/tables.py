"""The report's tables (the paper's Tables 2-6) from runs on the same samples."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from longtail_contrast.metrics import (
    category_table,
    long_tail_table,
    min_ade,
    min_fde,
    miss_rate,
    subset_means,
    worst_case_table,
)

from ..model.losses import best_mode
from .predictions import (
    CURVE_PERCENTS,
    MISS_THRESHOLD,
    OVERALL_KS,
    PERCENTS,
    WORST_CASE_K,
    RunPredictions,
    Table,
)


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
    full = {run.name: run_errors(run, steps) for run in runs}
    error_steps = _error_steps(error_horizon, first.dt, steps)
    table2 = {run.name: run_errors(run, error_steps) for run in runs}
    table2_valid = first.future_valid[:, :error_steps].any(dim=1)

    by_risk: dict[str, dict[str, Table]] = {}
    by_category: dict[str, dict[str, Table]] = {}
    present = list(category_table(full[first.name], first.categories, evaluated))
    for label, count in horizons.items():
        valid = first.future_valid[:, :count].any(dim=1)
        by_risk[label], by_category[label] = {}, {}
        for run in runs:
            errors = run_errors(run, count)
            by_risk[label][run.name] = long_tail_table(
                errors, first.collision_risk, PERCENTS, valid
            )
            found = category_table(errors, first.categories, valid)
            by_category[label][run.name] = {
                name: found.get(name, {"count": 0.0}) for name in present
            } | {"All": subset_means(errors, valid)}

    worst_k = {run.name: min(WORST_CASE_K, run.num_modes) for run in runs}
    worst = worst_case_table(
        {run.name: run_errors(run, steps, worst_k[run.name]) for run in runs},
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


def run_errors(run: RunPredictions, steps: int, k: int | None = None) -> dict[str, Tensor]:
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
        errors = run_errors(run, steps, k)
        metrics[f"minADE_{k}"], metrics[f"minFDE_{k}"] = errors["minADE"], errors["minFDE"]
        for criterion in ("final", "any"):
            metrics[f"MR_{k}_{criterion}"] = miss_rate(
                run.positions, run.future, run.future_valid, run.probs, k, MISS_THRESHOLD, criterion
            )
    return subset_means(metrics, evaluated)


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
    return subset_means(metrics, evaluated)
