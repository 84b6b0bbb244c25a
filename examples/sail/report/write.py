"""`write_report`: the Markdown, the CSV tables and the plots of a report folder."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from .markdown import markdown
from .plots import plot_error_vs_tail, plot_risk_heatmap, plot_stability, plot_worst_cases
from .predictions import RunPredictions
from .tables import compute_tables
from .tidy import write_csvs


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
    write_csvs(out / "tables", tables)
    plots = {
        "error_vs_tail": plot_error_vs_tail(out / "plots" / "error_vs_tail.png", tables),
        "efc_stability": plot_stability(out / "plots" / "efc_stability.png", runs),
        "risk_horizon_heatmap": plot_risk_heatmap(
            out / "plots" / "risk_horizon_heatmap.png", tables
        ),
        "worst_cases": plot_worst_cases(out / "plots" / "worst_cases.png", runs[0]),
    }
    path = out / "report.md"
    path.write_text(markdown(title, tables, plots), encoding="utf-8")
    return path
