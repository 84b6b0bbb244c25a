"""Which part moves the tail: the paper's Table 8 rows A–E against full SAIL, `F`.

``python -m examples.sail study ... --synthetic-converged results/synthetic_converged`` writes
``study_ablation.csv``, ``study_ablation.md`` and its plot beside the study's other tables, and
``--synthetic-earlier-cap`` the same of that cap's runs as ``study_ablation_cap_N.*``.

Each of A–E is `F` with one part removed, with the paper's own fallbacks (`variants.SETTINGS`):
A draws one augmentation at random from the same pool instead of the attribute-guided policy,
B drops the attribute loss, C drops AMCL, D clusters once after the warm-up and keeps those
pseudo-labels, E drops FDCL. They run on the generated world at its converged budget, where the
rare behaviours are labelled by construction, and each is compared with `F` of the same seed:
the change of minFDE paired per sample with the two-level bootstrap
(`intervals.paired_changes`). A positive change means that the removed part lowered the error.
"""

from __future__ import annotations

from pathlib import Path

from .figures import draw_forest, pyplot, save_figure
from .study import (
    COLUMNS,
    CONVERGED,
    change_text,
    study_rows,
    synthetic_errors,
    synthetic_subsets,
    write_csv,
)

__all__ = [
    "ABLATED",
    "PARTS",
    "ablation_markdown",
    "ablation_rows",
    "plot_ablation",
    "write_ablation",
]

PARTS = {
    "A": "AGTA (a random augmentation instead)",
    "B": "ADP's attribute loss",
    "C": "AMCL",
    "D": "EFC (clusters fixed after the warm-up)",
    "E": "FDCL",
}
ABLATED = tuple(PARTS)
REFERENCE = "F"


def ablation_rows(
    out: Path,
    heldout_seed: int,
    seeds: list[int],
    *,
    budget: str = CONVERGED,
    resamples: int = 2000,
) -> list[dict[str, object]]:
    """The rows of every cached ablation of the generated world's cache ``out`` (its runs of
    ``budget``), `study.COLUMNS` and ``reference`` (`F`): each of A–E under every ranking of
    `study.synthetic_subsets`, over the seeds it shares with `F` (none without them), and `F`
    itself over the seeds that some ablation was run on, so that its minFDE is the one the
    changes are measured from once every ablation has the same seeds."""
    if not (out / "baselines.pt").exists():
        return []
    errors = synthetic_errors(out, heldout_seed, seeds, (REFERENCE, *ABLATED))
    ablated = {seed for variant in ABLATED for seed in errors.get(variant, {})}
    full = errors.get(REFERENCE, {})
    errors[REFERENCE] = {seed: full[seed] for seed in sorted(ablated & set(full))}
    subsets = synthetic_subsets(out, heldout_seed)
    rows = study_rows(
        "synthetic", errors, subsets, budget=budget, reference=REFERENCE, resamples=resamples
    )
    return [row | {"reference": REFERENCE} for row in rows]


def ablation_columns(rows: list[dict[str, object]]) -> list[tuple[str, str]]:
    """The table's ``(ranking, subset)`` columns: each labelled behaviour, the Top 1 % by
    constant velocity's error, and All."""
    behaviours = [
        ("world", str(r["subset"]))
        for r in rows
        if r["ranking"] == "world" and r["subset"] not in ("Rest", "All")
    ]
    return [*dict.fromkeys(behaviours), ("cv", "Top 1%"), ("world", "All")]


def ablation_markdown(rows: list[dict[str, object]], *, name: str = "study_ablation") -> str:
    """One table: `F`'s minFDE (m) on each column of `ablation_columns`, then a row per
    ablation with its change against `F` (%) and the 95 % interval, in bold where the interval
    lies entirely above 0 (the removed part lowered the error) and in italics where it lies
    entirely below 0 (the removed part raised it); below it `plot_ablation`'s figure,
    ``NAME.png`` beside it."""
    if not rows:
        return "No ablation run is cached yet.\n"
    columns = ablation_columns(rows)
    cell = {(r["variant"], r["ranking"], r["subset"]): r for r in rows}
    names = [
        f"{subset} ({cell[REFERENCE, ranking, subset]['n_samples']})"
        if ranking == "world"
        else f"{subset} by `{ranking}` ({cell[REFERENCE, ranking, subset]['n_samples']})"
        for ranking, subset in columns
    ]
    reference = [f"{float(cell[REFERENCE, r, s]['minFDE']):.3f} m" for r, s in columns]
    first = columns[0]
    lines = [
        "| Variant | Removed | Seeds | " + " | ".join(names) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in columns) + " |",
        f"| `{REFERENCE}` | nothing | {cell[REFERENCE, first[0], first[1]]['n_seeds']} | "
        + " | ".join(reference)
        + " |",
    ]
    for variant in dict.fromkeys(r["variant"] for r in rows if r["variant"] != REFERENCE):
        texts = []
        for ranking, subset in columns:
            v = cell[variant, ranking, subset]
            figure = change_text(v)
            if float(v["ci_low_pct"]) > 0:
                figure = f"**{figure}**"
            elif float(v["ci_high_pct"]) < 0:
                figure = f"*{figure}*"
            texts.append(figure)
        seeds = cell[variant, first[0], first[1]]["n_seeds"]
        lines.append(f"| `{variant}` | {PARTS[variant]} | {seeds} | " + " | ".join(texts) + " |")
    lines += ["", f"![The ablation's changes against F with their intervals]({name}.png)"]
    return "\n".join(lines) + "\n"


def plot_ablation(rows: list[dict[str, object]], path: Path) -> Path:
    """A forest plot of `ablation_markdown`'s table: one line per (column, ablation), its
    change of minFDE against `F` with the 95 % interval."""
    plt = pyplot()

    cell = {(r["variant"], r["ranking"], r["subset"]): r for r in rows}
    columns = [
        (ranking, subset, subset if ranking == "world" else f"{subset} by {ranking}")
        for ranking, subset in ablation_columns(rows)
    ]
    variants = [v for v in dict.fromkeys(r["variant"] for r in rows) if v != REFERENCE]
    lines = len(columns) * len(variants) + len(columns) // 2
    figure, axis = plt.subplots(figsize=(7.5, 0.32 * lines + 1.5))
    draw_forest(axis, cell, columns, variants)
    (budget,) = {str(r["budget"]).replace("_", " ") for r in rows}
    axis.set_title(f"The generated world, {budget} budget: one part of F removed", fontsize=10)
    axis.set_xlabel("minFDE change against F (%), 95 % interval; positive: the part helps")
    return save_figure(figure, path)


def write_ablation(
    rows: list[dict[str, object]], folder: Path, *, name: str = "study_ablation"
) -> list[Path]:
    """``NAME.csv`` (`ablation_rows`), ``NAME.md`` and, once an ablation is cached,
    ``NAME.png`` in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    table, text = folder / f"{name}.csv", folder / f"{name}.md"
    write_csv(rows, table, (*COLUMNS, "reference"))
    text.write_text(ablation_markdown(rows, name=name))
    if not rows:  # no figure of runs that are no longer cached here
        (folder / f"{name}.png").unlink(missing_ok=True)
        return [table, text]
    return [table, text, plot_ablation(rows, folder / f"{name}.png")]
