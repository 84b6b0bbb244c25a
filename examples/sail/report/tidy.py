"""The report's tables as tidy CSV (``tables/*.csv``)."""

from __future__ import annotations

import csv
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from .predictions import CURVE_PERCENTS, ERRORS, Table


def write_csvs(folder: Path, tables: Mapping[str, Any]) -> None:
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
