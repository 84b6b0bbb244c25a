"""The report's Markdown (``report.md``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from longtail_contrast.metrics import (
    format_table,
)

from .predictions import DRAWN_MODES, ERRORS, MISS_THRESHOLD, WORST_SCENES, Table


def markdown(title: str, tables: Mapping[str, Any], plots: Mapping[str, Path | None]) -> str:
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
