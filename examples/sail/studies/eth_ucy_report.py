"""The ETH/UCY leave-one-scene-out tables from the cached runs of `eth_ucy_benchmark`.

``eth_ucy.csv`` (one row per scene, variant, seed, ranking and subset; `collect`,
`write_csv`), ``eth_ucy_tables.md`` (`report_markdown`: per-scene AVG tables, the Top 1 %
table, the paired changes, constant velocity under two window protocols, and the pooled
section, `pooled_report`) and ``eth_ucy_tails.png`` (`plot_tails`). Two rankings define the
tails: ``cv`` (constant velocity's FDE) and ``plain`` (variant 0's FDE with the same seed).
"""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

import torch
from torch import Tensor

from longtail_contrast.metrics import long_tail_table

from .figures import pyplot, save_figure
from .intervals import percent_change
from .pooled import pooled_changes, pooled_markdown, pooled_rankings
from .run_cache import run_of
from .variants import TRAINED

BASELINES = ("cv1", "cv20")
COLUMNS = {"ade": "minADE", "fde": "minFDE", "ade1": "minADE_1", "fde1": "minFDE_1"}
TOP1 = ("minADE_1", "minFDE_1")
SUBSETS = ("Top 1%", "Top 2%", "Top 3%", "Top 4%", "Top 5%", "Rest", "All")


def collect(out: Path, scenes: list[str]) -> list[dict[str, object]]:
    """The CSV rows of every cached run: scene, variant, seed, ranking, subset, minADE, minFDE
    (best of 20) and minADE_1, minFDE_1 (the most probable mode; None for ``cv20``, whose
    samples have no probabilities, and for runs cached before they were measured)."""
    rows: list[dict[str, object]] = []
    for scene in scenes:
        folder = out / scene
        if not (folder / "baselines.pt").exists():
            continue
        baselines = torch.load(folder / "baselines.pt", weights_only=False)
        runs: dict[tuple[str, int], dict[str, Tensor]] = {}
        for path in sorted(folder.glob("*-s*.pt")):
            result = torch.load(path, weights_only=False)
            runs[run_of(path)] = {key: result[key] for key in COLUMNS if key in result}
        seeds = sorted({seed for _, seed in runs} | {0})
        for seed in seeds:
            rankings = {"cv": baselines["cv1"][1]}
            if ("0", seed) in runs:
                rankings["plain"] = runs[("0", seed)]["fde"]
            entries = {v: runs[(v, seed)] for v in TRAINED if (v, seed) in runs}
            if seed == seeds[0]:
                cv1_ade, cv1_fde = baselines["cv1"]
                entries["cv1"] = {"ade": cv1_ade, "fde": cv1_fde, "ade1": cv1_ade, "fde1": cv1_fde}
                entries["cv20"] = dict(zip(("ade", "fde"), baselines["cv20"], strict=True))
            for ranking, rank_by in rankings.items():
                for variant, errors in entries.items():
                    columns = {COLUMNS[key]: value for key, value in errors.items()}
                    table = long_tail_table(columns, rank_by)
                    for subset in SUBSETS:
                        row = {
                            "scene": scene,
                            "variant": variant,
                            "seed": seed if variant not in BASELINES else 0,
                            "ranking": ranking,
                            "subset": subset,
                        }
                        rows.append(row | {c: table[subset].get(c) for c in COLUMNS.values()})
    return rows


def write_csv(rows: list[dict[str, object]], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    columns = ["scene", "variant", "seed", "ranking", "subset", *COLUMNS.values()]
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            numbers = {c: "" if row[c] is None else f"{row[c]:.4f}" for c in COLUMNS.values()}
            writer.writerow(row | numbers)


def _cell(values: list[tuple[float, float]]) -> str:
    """``"ADE/FDE"``, with ``± std`` over seeds when there are several."""
    ades, fdes = [v[0] for v in values], [v[1] for v in values]
    if len(values) == 1:
        return f"{ades[0]:.2f}/{fdes[0]:.2f}"
    return (
        f"{statistics.mean(ades):.2f}±{statistics.stdev(ades):.2f}/"
        f"{statistics.mean(fdes):.2f}±{statistics.stdev(fdes):.2f}"
    )


def scenes_present(rows: list[dict[str, object]], scenes: list[str]) -> list[str]:
    """The scenes of ``scenes`` that have rows, in their order."""
    have = {row["scene"] for row in rows}
    return [scene for scene in scenes if scene in have]


def seed_means(
    rows: list[dict[str, object]],
    scenes: list[str],
    scene: str,
    variant: str,
    ranking: str,
    subset: str,
    metrics: tuple[str, str] = ("minADE", "minFDE"),
) -> dict[int, tuple[float, float]]:
    """The (ADE, FDE) ``metrics`` of a table cell per seed; for ``scene="AVG"`` the mean over
    ``scenes``, only for the seeds that have every one of them. Rows without the metrics
    (None) are skipped."""
    per_seed: dict[int, list[tuple[float, float]]] = {}
    wanted = (variant, ranking, subset)
    ade, fde = metrics
    for row in rows:
        if (
            (row["variant"], row["ranking"], row["subset"]) == wanted
            and scene in ("AVG", row["scene"])
            and row.get(ade) is not None
        ):
            per_seed.setdefault(row["seed"], []).append((row[ade], row[fde]))
    return {
        seed: (statistics.mean(a for a, _ in v), statistics.mean(f for _, f in v))
        for seed, v in sorted(per_seed.items())
        if scene != "AVG" or len(v) == len(scenes)
    }


def paired_changes(
    rows: list[dict[str, object]], scenes: list[str], variant: str, ranking: str, subset: str
) -> list[float]:
    """The AVG minFDE change of ``variant`` against variant 0 trained with the same seed, in
    %, one per seed that both have (negative is better)."""
    ours = seed_means(rows, scenes, "AVG", variant, ranking, subset)
    plain = seed_means(rows, scenes, "AVG", "0", ranking, subset)
    return [percent_change(ours[s][1], plain[s][1]) for s in ours if s in plain]


def gain_table(rows: list[dict[str, object]], scenes: list[str]) -> str:
    """Each long-tail variant's `paired_changes` on the Top 1 % by either ranking and on All:
    mean ± std over the seeds."""
    present = scenes_present(rows, scenes)
    columns = [("cv", "Top 1%"), ("plain", "Top 1%"), ("cv", "All")]  # All has no ranking
    lines = [
        "AVG minFDE change against variant 0 trained with the same seed (%; negative is "
        "better), mean ± std over the seeds; n is the number of seeds.",
        "",
        "| Variant | n | Top 1% (`cv`) | Top 1% (`plain`) | All |",
        "| --- | --- | --- | --- | --- |",
    ]
    for variant in TRAINED[1:]:
        cells, count = [], 0
        for ranking, subset in columns:
            changes = paired_changes(rows, present, variant, ranking, subset)
            count = max(count, len(changes))
            cells.append(_spread(changes))
        if count:
            lines.append(f"| {variant} | {count} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _spread(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:+.1f}"
    return f"{statistics.mean(values):+.1f} ± {statistics.stdev(values):.1f}"


def section(name: str, text: str) -> str:
    """``text`` between the markers of a pymdownx.snippets section, so that a docs page can
    include it alone with ``--8<-- "eth_ucy_tables.md:name"``."""
    return f"<!-- --8<-- [start:{name}] -->\n{text}<!-- --8<-- [end:{name}] -->\n"


def report_markdown(
    rows: list[dict[str, object]],
    scenes: list[str],
    truncated: dict[str, dict[str, tuple[float, float]]],
) -> str:
    """``eth_ucy_tables.md``: the sections ``overall`` and ``tails`` (`markdown_tables`),
    ``top1`` (`top1_table`), ``gains`` (`gain_table`) and ``protocol`` (`protocol_table`)."""
    return "\n".join(
        [
            markdown_tables(rows, scenes),
            section("top1", top1_table(rows, scenes)),
            section("gains", gain_table(rows, scenes)),
            section("protocol", protocol_table(rows, truncated)),
        ]
    )


def markdown_tables(rows: list[dict[str, object]], scenes: list[str]) -> str:
    """Two sections: ``overall``, All per scene + AVG; ``tails``, the tails on AVG per
    ranking."""
    present = scenes_present(rows, scenes)
    variants = [v for v in (*BASELINES, *TRAINED) if any(r["variant"] == v for r in rows)]

    def values(scene: str, variant: str, ranking: str, subset: str) -> list[tuple[float, float]]:
        return list(seed_means(rows, present, scene, variant, ranking, subset).values())

    lines = [
        "Best-of-20 minADE/minFDE (m) on each scene's test split, all samples; mean ± standard "
        "deviation over seeds where there are several.",
        "",
        "| Variant | " + " | ".join([*present, "AVG"]) + " |",
        "| --- | " + " | ".join("---" for _ in [*present, "AVG"]) + " |",
    ]
    for variant in variants:
        cells = [values(s, variant, "cv", "All") for s in [*present, "AVG"]]
        lines.append(f"| {variant} | " + " | ".join(_cell(c) if c else "-" for c in cells) + " |")
    overall = "\n".join(lines) + "\n"
    blocks = []
    for ranking, title in (("cv", "constant velocity's FDE"), ("plain", "variant 0's FDE")):
        lines = [
            f"Tails ranked by {title} (`{ranking}`), averaged over the scenes (AVG).",
            "",
            "| Variant | " + " | ".join(SUBSETS) + " |",
            "| --- | " + " | ".join("---" for _ in SUBSETS) + " |",
        ]
        for variant in variants:
            cells = [values("AVG", variant, ranking, subset) for subset in SUBSETS]
            if any(cells):
                lines.append(
                    f"| {variant} | " + " | ".join(_cell(c) if c else "-" for c in cells) + " |"
                )
        blocks.append("\n".join(lines) + "\n")
    tails = "\n".join(blocks)
    return section("overall", overall) + "\n" + section("tails", tails)


def top1_table(rows: list[dict[str, object]], scenes: list[str]) -> str:
    """minADE_1/minFDE_1 (the most probable mode) per scene and AVG, next to best of 20 on
    AVG, all samples, for every run that has them."""
    present = scenes_present(rows, scenes)
    lines = [
        "The most probable mode: minADE_1/minFDE_1 (m) on each scene's test split, all "
        "samples, next to best of 20 on AVG; mean ± std over seeds where there are several.",
        "",
        "| Variant | " + " | ".join([*present, "AVG", "AVG best of 20"]) + " |",
        "| --- | " + " | ".join("---" for _ in [*present, "AVG", "AVG best of 20"]) + " |",
    ]
    for variant in (*BASELINES, *TRAINED):
        top1 = [
            list(seed_means(rows, present, s, variant, "cv", "All", TOP1).values())
            for s in [*present, "AVG"]
        ]
        if not any(top1):
            continue
        best = list(seed_means(rows, present, "AVG", variant, "cv", "All").values())
        cells = [_cell(c) if c else "-" for c in [*top1, best]]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def protocol_table(
    rows: list[dict[str, object]], truncated: dict[str, dict[str, tuple[float, float]]]
) -> str:
    """Constant velocity on this benchmark's full windows (from ``rows``) and on the
    constant-velocity paper's truncated ones (``truncated[scene][baseline]``, from
    `truncated_protocol_constant_velocity`), per scene and AVG."""
    scenes = list(truncated)
    lines = [
        "Constant velocity under two window protocols: minADE/minFDE (m), test splits.",
        "",
        "| Baseline | Windows | " + " | ".join([*scenes, "AVG"]) + " |",
        "| --- | --- | " + " | ".join("---" for _ in [*scenes, "AVG"]) + " |",
    ]
    for baseline in BASELINES:
        full = [
            list(seed_means(rows, scenes, s, baseline, "cv", "All").values())
            for s in [*scenes, "AVG"]
        ]
        cut = [truncated[s][baseline] for s in scenes]
        cut.append(tuple(statistics.mean(v[i] for v in cut) for i in (0, 1)))
        lines.append(
            f"| {baseline} | 20 steps (this benchmark) | "
            + " | ".join(_cell(c) if c else "-" for c in full)
            + " |"
        )
        lines.append(
            f"| {baseline} | 10–20 steps (CV paper's code) | "
            + " | ".join(_cell([c]) for c in cut)
            + " |"
        )
    return "\n".join(lines) + "\n"


def plot_tails(rows: list[dict[str, object]], scenes: list[str], path: Path) -> Path:
    """AVG minFDE per subset (ranked by constant velocity) per variant, and each trained
    variant's `paired_changes` against variant 0 per subset (mean, with the std over seeds
    as error bars)."""
    plt = pyplot()

    present = scenes_present(rows, scenes)

    def avg(variant: str, subset: str) -> float | None:
        per_seed = seed_means(rows, present, "AVG", variant, "cv", subset)
        return statistics.mean(fde for _, fde in per_seed.values()) if per_seed else None

    variants = [v for v in (*BASELINES, *TRAINED) if avg(v, "All") is not None]
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.2))
    positions = range(len(SUBSETS))
    for number, variant in enumerate(variants):
        color = f"C{number}"  # one colour per variant in both panels
        values = [avg(variant, subset) for subset in SUBSETS]
        left.plot(positions, values, marker="o", label=variant, color=color)
        if variant not in TRAINED[1:]:
            continue
        changes = [paired_changes(rows, present, variant, "cv", subset) for subset in SUBSETS]
        if all(changes):
            means = [statistics.mean(c) for c in changes]
            spread = [statistics.stdev(c) if len(c) > 1 else 0.0 for c in changes]
            label = f"{variant} (n={len(changes[0])})"
            right.errorbar(
                positions, means, yerr=spread, marker="o", capsize=3, label=label, color=color
            )
    for ax in (left, right):
        ax.set_xticks(list(positions), SUBSETS)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    left.set_ylabel("AVG best-of-20 minFDE (m)")
    left.set_title("Tails by constant velocity's FDE")
    right.axhline(0.0, color="black", linewidth=0.8)
    right.set_ylabel("minFDE change vs variant 0, same seed (%)")
    right.set_title("Change against the plain predictor (below 0 is better)")
    return save_figure(figure, path, dpi=110)


def pooled_report(
    rows: list[dict[str, object]], out: Path, scenes: list[str], heldout_seed: int | None
) -> str:
    """The ``pooled`` section: every long-tail variant against variant 0 on the pooled tails
    (`pooled.pooled_changes`), over the seeds in ``rows`` but ``heldout_seed``."""
    present = scenes_present(rows, scenes)
    seeds = sorted({int(row["seed"]) for row in rows} - {heldout_seed})
    rankings = pooled_rankings(out, present, heldout_seed)
    changes = {v: pooled_changes(out, present, v, seeds, rankings) for v in TRAINED[1:]}
    return pooled_markdown({v: table for v, table in changes.items() if table})
