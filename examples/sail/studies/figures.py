"""What the studies' figures share: pyplot on the Agg canvas, a forest-plot panel (a line per
(column, variant), the change of minFDE with its 95 % interval, for the study's headline and
the ablation) and the PNG writer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["draw_forest", "log_metres", "pyplot", "save_figure"]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(figure: Any, path: Path, *, dpi: int = 120) -> Path:
    """Lay ``figure`` out, write it to ``path`` as a PNG (its folder created) and close it."""
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi)
    pyplot().close(figure)
    return path


def log_metres(axis: Any) -> None:
    """A logarithmic y axis on ``axis`` with ticks at round metres, as on a linear axis,
    rather than at powers of ten (validation curves: their flat ends are not squeezed under
    their first epochs)."""
    from matplotlib.ticker import MaxNLocator, NullLocator, ScalarFormatter

    axis.set_yscale("log")
    axis.yaxis.set_major_locator(MaxNLocator(nbins=6))
    axis.yaxis.set_major_formatter(ScalarFormatter())
    axis.yaxis.set_minor_locator(NullLocator())


def draw_forest(
    axis: Any,
    cell: dict[tuple[object, object, object], dict[str, object]],
    columns: list[tuple[str, str, str]],
    variants: list[str],
) -> None:
    """Draw on the matplotlib ``axis`` one point with its interval per (column, variant),
    grouped by column: ``cell`` maps ``(variant, ranking, subset)`` to a row of `study.COLUMNS`,
    ``columns`` are ``(ranking, subset, name)``; one colour per variant, in the legend, and a
    grey line at 0."""
    colours = pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    labels, y = [], 0.0
    for ranking, subset, name in columns:
        for index, variant in enumerate(variants):
            v = cell[variant, ranking, subset]
            change = float(v["change_pct"])
            error = [[change - float(v["ci_low_pct"])], [float(v["ci_high_pct"]) - change]]
            axis.errorbar(
                [change],
                [y],
                xerr=error,
                fmt="o",
                capsize=3,
                color=colours[index % len(colours)],
                label=variant if (ranking, subset) == columns[0][:2] else None,
            )
            labels.append(f"{name.replace('`', '')}  {variant}")
            y -= 1
        y -= 0.5
    positions = [-(i + 0.5 * (i // len(variants))) for i in range(len(columns) * len(variants))]
    axis.set_yticks(positions, labels, fontsize=8)
    axis.axvline(0.0, color="grey", linewidth=0.8)
    axis.grid(axis="x", alpha=0.3)
    axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="variant")
