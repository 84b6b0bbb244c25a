"""The report's plots (``plots/*.png``)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from longtail_contrast.plots import plot_stability as draw_stability

from .predictions import CURVE_PERCENTS, DRAWN_MODES, ERRORS, WORST_SCENES, RunPredictions
from .tables import run_errors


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


def plot_error_vs_tail(path: Path, tables: Mapping[str, Any]) -> Path:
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


def plot_stability(path: Path, runs: Sequence[RunPredictions]) -> Path | None:
    """The EFC ARI over epochs of every run with records (the paper's Fig. 7); None if none."""
    recorded = [run for run in runs if run.stability]
    if not recorded:
        return None
    figure = _figure(6, 3.5)
    ax = figure.add_subplot()
    for run in recorded:
        epochs, aris = zip(*run.stability, strict=True)
        draw_stability(epochs, aris, ax=ax, label=run.name)
    ax.legend()
    return _save(figure, path)


def plot_risk_heatmap(path: Path, tables: Mapping[str, Any]) -> Path:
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


def plot_worst_cases(path: Path, run: RunPredictions) -> Path:
    """The scenes where ``run``'s minFDE is largest, in the agent frame."""
    fde = run_errors(run, run.future.shape[1])["minFDE"]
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
