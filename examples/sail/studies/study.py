"""The study's results: ``study.csv``, its Markdown tables and plot, from the cached runs.

``python -m examples.sail study --eth-ucy results/eth_ucy_modes --out docs/results``

One row per (dataset, variant, ranking, subset), with the columns of `COLUMNS`: the number of
seeds and of windows, minADE and minFDE (best of K, metres, mean over seeds of the subset's
mean) and the mean paired change of minFDE against variant 0 of the same seed with its 95 %
two-level bootstrap interval (`intervals.paired_changes`; variant 0's own rows read 0).

Rows of the controlled study (`synthetic_study`, ``--synthetic``) also rank by the world's
own behaviour labels (``world``: one subset per rare behaviour, ``Rest`` the ordinary samples).
ETH/UCY rows are over the pooled test windows of the five leave-one-out scenes (`pooled`),
ranked by constant velocity's FDE (``cv``) and by variant 0 trained with a seed that is not
compared (``plain_heldout``). Nothing is trained here: a run that is not cached is left out.
``study_selection.md`` shows the validation-only choice among the objective's options
(`selection`).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import torch
from torch import Tensor

from longtail_contrast.attributes import tail_subsets

from ..data.eth_ucy import SCENES
from .curves import plot_curves
from .figures import draw_forest, pyplot, save_figure
from .intervals import Change, paired_changes
from .kept_epochs import selected_epochs
from .per_seed import Means, eth_ucy_means, seed_markdown, world_means
from .pooled import PERCENTS, pooled_metrics, pooled_rankings
from .run_cache import run_file, shared_budget
from .selection import choose, selection_markdown, val_changes

__all__ = [
    "COLUMNS",
    "change_text",
    "eth_ucy_errors",
    "headline_markdown",
    "shared_cap",
    "study_markdown",
    "study_rows",
    "synthetic_errors",
    "synthetic_subsets",
    "write_csv",
    "write_study",
]

COLUMNS = (
    "dataset",
    "budget",
    "variant",
    "ranking",
    "subset",
    "n_seeds",
    "n_samples",
    "minADE",
    "minFDE",
    "change_pct",
    "ci_low_pct",
    "ci_high_pct",
)
VARIANTS = ("0", "F", "Fw", "Fn", "Fp", "Fk")
DATASET_NAMES = {"eth_ucy": "ETH/UCY, pooled", "synthetic": "The generated world"}
HALF_PASS, CONVERGED = "half_pass", "converged"  # the budgets: 8 x 2,048 windows; Budget.converged
Errors = dict[str, dict[int, dict[str, Tensor]]]  # variant → seed → metric → (W,)


def eth_ucy_errors(
    out: Path, seeds: list[int], scenes: list[str], variants: tuple[str, ...] = VARIANTS
) -> Errors:
    """Variant → seed → ``{"ade", "fde"}`` pooled test errors of every cached run that has
    every scene (`pooled.pooled_metrics`)."""
    errors: Errors = {}
    for variant in variants:
        for seed in seeds:
            pooled = pooled_metrics(out, scenes, variant, seed, ("ade", "fde"))
            if pooled is not None:
                errors.setdefault(variant, {})[seed] = pooled
    return errors


def study_rows(
    dataset: str,
    errors: Errors,
    subsets: dict[str, dict[str, Tensor]],
    *,
    budget: str = HALF_PASS,
    reference: str = "0",
    resamples: int = 2000,
) -> list[dict[str, object]]:
    """The rows of one dataset at one ``budget`` (`HALF_PASS`, `CONVERGED` or ``cap_N``, a
    shorter cap that the world's converged runs replace): every variant of ``errors``
    (``reference`` among them, variant 0 unless told) under every ranking → subset → ``(W,)``
    bool mask of ``subsets``. A variant is compared over the seeds it shares with the
    reference."""
    plain = errors.get(reference, {})
    compared = {variant: runs for variant, runs in errors.items() if set(runs) & set(plain)}
    if set(compared) <= {reference}:
        return []  # nothing is compared yet: no table of the reference alone
    fde = {variant: {s: runs[s]["fde"] for s in runs} for variant, runs in compared.items()}
    reference_fde = fde.pop(reference, {})  # its own rows read 0
    changes: dict[tuple[str, str], dict[str, Change]] = {}
    known: dict[bytes, dict[str, Change]] = {}  # a mask of another ranking (All) is computed once
    for ranking, masks in subsets.items():
        for subset, mask in masks.items():
            key = mask.numpy().tobytes()
            if key not in known and fde:
                known[key] = paired_changes(fde, reference_fde, mask, resamples=resamples)
            changes[ranking, subset] = known.get(key, {})
    rows: list[dict[str, object]] = []
    for variant, runs in compared.items():
        seeds = sorted(set(runs) & set(plain))
        for ranking, masks in subsets.items():
            for subset, mask in masks.items():
                means = {
                    metric: sum(float(runs[s][metric][mask].mean()) for s in seeds) / len(seeds)
                    for metric in ("ade", "fde")
                }
                change = changes[ranking, subset].get(variant, (0.0, 0.0, 0.0))
                row = {"dataset": dataset, "budget": budget, "variant": variant, "ranking": ranking,
                       "subset": subset, "n_seeds": len(seeds), "n_samples": int(mask.sum()),
                       "minADE": means["ade"], "minFDE": means["fde"]}  # fmt: skip
                rows.append(row | dict(zip(COLUMNS[-3:], change, strict=True)))
    return rows


def change_text(row: dict[str, object]) -> str:
    """A row's change of minFDE and its 95 % interval, ``"+1.2 % [-0.4, +2.8]"``."""
    return f"{row['change_pct']:+.1f} % [{row['ci_low_pct']:+.1f}, {row['ci_high_pct']:+.1f}]"


def _cell(row: dict[str, object]) -> str:
    if row["variant"] == "0":
        return f"{row['minFDE']:.3f}"
    return f"{row['minFDE']:.3f} ({change_text(row)})"


def study_markdown(rows: list[dict[str, object]]) -> str:
    """One table per (dataset, budget, ranking): a row per variant, a column per subset with
    minFDE and, for every variant but 0, its change against 0 and the interval."""
    lines: list[str] = []
    keys = list(dict.fromkeys((r["dataset"], r["budget"], r["ranking"]) for r in rows))
    for dataset, budget, ranking in keys:
        block = [
            r
            for r in rows
            if (r["dataset"], r["budget"], r["ranking"]) == (dataset, budget, ranking)
        ]
        subsets = list(dict.fromkeys(r["subset"] for r in block))
        sizes = ", ".join(
            f"{s} {next(r['n_samples'] for r in block if r['subset'] == s)}" for s in subsets
        )
        notes = ""
        if any(r["n_seeds"] == 1 for r in block if r["variant"] != "0"):
            notes += (
                " A one-seed interval holds the windows' sampling only, not the spread between"
                " seeds."
            )
        if len({r["n_seeds"] for r in block}) > 1:
            notes += (
                " Each row's minFDE averages over its own seeds; its change is paired with"
                " variant 0 on those seeds."
            )
        lines += [
            f"### {dataset}, {budget.replace('_', ' ')} budget, ranking `{ranking}`",
            "",
            f"minFDE (m) and its change against variant 0 of the same seed (%, negative is "
            f"better, 95 % paired bootstrap interval). Windows: {sizes}.{notes}",
            "",
            "| Variant | Seeds | " + " | ".join(subsets) + " |",
            "| --- | --- | " + " | ".join("---" for _ in subsets) + " |",
        ]
        for variant in dict.fromkeys(r["variant"] for r in block):
            cells = {r["subset"]: r for r in block if r["variant"] == variant}
            seeds = next(iter(cells.values()))["n_seeds"]
            lines.append(
                f"| {variant} | {seeds} | " + " | ".join(_cell(cells[s]) for s in subsets) + " |"
            )
        lines.append("")
    return "\n".join(lines) if lines else "No run is cached yet.\n"


def headline_columns(block: list[dict[str, object]]) -> list[tuple[str, str, str]]:
    """The headline's ``(ranking, subset, name)`` columns of one (dataset, budget) block: on
    ETH/UCY the pooled Top 1 % under each ranking and All; on the generated world each
    labelled behaviour (ranking ``world``) and All. ``name`` gives the subset's windows."""
    rankings = {r["ranking"] for r in block}
    if "world" in rankings:
        wanted = [("world", r["subset"]) for r in block if r["ranking"] == "world"]
        wanted = [c for c in dict.fromkeys(wanted) if c[1] != "Rest"]
    else:
        wanted = [(k, "Top 1%") for k in ("cv", "plain_heldout") if k in rankings]
        wanted.append((wanted[0][0], "All"))
    columns = []
    for ranking, subset in wanted:
        size = next(
            r["n_samples"] for r in block if (r["ranking"], r["subset"]) == (ranking, subset)
        )
        name = f"All ({size})" if subset == "All" else f"{subset} by `{ranking}` ({size})"
        columns.append((ranking, subset, name))
    return columns


def headline_blocks(
    rows: list[dict[str, object]],
) -> dict[tuple[str, str], list[dict[str, object]]]:
    """``(dataset, budget)`` → its rows, in the order of ``rows``."""
    blocks: dict[tuple[str, str], list[dict[str, object]]] = {}
    for row in rows:
        blocks.setdefault((str(row["dataset"]), str(row["budget"])), []).append(row)
    return blocks


def headline_markdown(rows: list[dict[str, object]]) -> str:
    """The study's headline, one table per (dataset, budget) with every variant but 0 (see
    `headline_columns`): each cell the change of minFDE against variant 0 with its 95 %
    interval, in bold where the interval lies entirely below 0."""
    lines: list[str] = []
    for (dataset, budget), block in headline_blocks(rows).items():
        columns = headline_columns(block)
        cell = {(r["variant"], r["ranking"], r["subset"]): r for r in block}
        lines += [
            f"### {DATASET_NAMES[dataset]}, {budget.replace('_', ' ')} budget",
            "",
            "| Variant | Seeds | " + " | ".join(name for _, _, name in columns) + " |",
            "| --- | --- | " + " | ".join("---" for _ in columns) + " |",
        ]
        for variant in dict.fromkeys(r["variant"] for r in block if r["variant"] != "0"):
            seeds = next(r["n_seeds"] for r in block if r["variant"] == variant)
            text = []
            for ranking, subset, _ in columns:
                v = cell[variant, ranking, subset]
                figure = change_text(v)
                text.append(f"**{figure}**" if float(v["ci_high_pct"]) < 0 else figure)
            lines.append(f"| `{variant}` | {seeds} | " + " | ".join(text) + " |")
        lines.append("")
    return "\n".join(lines) if lines else "No run is cached yet.\n"


def plot_study(rows: list[dict[str, object]], path: Path) -> Path:
    """A forest plot of the headline (`headline_markdown`): one panel per (dataset, budget),
    one line per (column, variant), the change of minFDE against variant 0 with its 95 %
    interval, a line at 0 and one at the target's −10 %."""
    plt = pyplot()

    blocks = headline_blocks(rows)
    heights = []
    for block in blocks.values():
        variants = {r["variant"] for r in block} - {"0"}
        heights.append(len(headline_columns(block)) * len(variants) + 1)
    figure, axes = plt.subplots(
        len(blocks),
        1,
        figsize=(7.5, 0.32 * sum(heights) + 1.2 * len(blocks)),
        squeeze=False,
        gridspec_kw={"height_ratios": heights},
    )
    for axis, ((dataset, budget), block) in zip(axes[:, 0], blocks.items(), strict=True):
        variants = [v for v in dict.fromkeys(r["variant"] for r in block) if v != "0"]
        cell = {(r["variant"], r["ranking"], r["subset"]): r for r in block}
        draw_forest(axis, cell, headline_columns(block), variants)
        axis.axvline(-10.0, color="grey", linewidth=0.8, linestyle=":")
        axis.set_title(f"{DATASET_NAMES[dataset]}, {budget.replace('_', ' ')} budget", fontsize=10)
    axes[-1, 0].set_xlabel("minFDE change against variant 0 (%), 95 % interval; dotted: −10 %")
    return save_figure(figure, path)


def write_csv(
    rows: list[dict[str, object]], path: Path, columns: tuple[str, ...] = COLUMNS
) -> None:
    """``rows`` as a CSV file of ``columns``, floats to 4 decimals."""
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4f}" if isinstance(v, float) else v for k, v in row.items()})


def write_study(rows: list[dict[str, object]], folder: Path) -> list[Path]:
    """``study.csv``, ``study_tables.md``, ``study_headline.md`` and ``study.png`` in
    ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    table = folder / "study.csv"
    write_csv(rows, table)
    tables = folder / "study_tables.md"
    tables.write_text(study_markdown(rows))
    headline = folder / "study_headline.md"
    headline.write_text(headline_markdown(rows))
    return [table, tables, headline, plot_study(rows, folder / "study.png")]


def eth_ucy_rows(
    out: Path,
    heldout_seed: int,
    seeds: list[int],
    scenes: tuple[str, ...] = SCENES,
    budget: str = HALF_PASS,
) -> list[dict[str, object]]:
    """The ETH/UCY rows of the cache ``out`` (`eth_ucy_benchmark`'s ``--out``), over
    ``seeds`` but ``heldout_seed``, which ranks the ``plain_heldout`` tails; none until every
    scene has its baselines."""
    if not all((out / scene / "baselines.pt").exists() for scene in scenes):
        return []  # the pooled windows need every scene: no rows until each has landed
    compared = [s for s in seeds if s != heldout_seed]
    rankings = pooled_rankings(out, list(scenes), heldout_seed)
    subsets = {name: tail_subsets(rank_by, PERCENTS) for name, rank_by in rankings.items()}
    errors = eth_ucy_errors(out, compared, list(scenes))
    return study_rows("eth_ucy", errors, subsets, budget=budget)


def scene_folders(out: Path, scenes: tuple[str, ...] = SCENES) -> dict[str, Path]:
    """Scene → its folder of runs in an ETH/UCY cache ``out``."""
    return {scene: out / scene for scene in scenes}


def synthetic_errors(
    out: Path, heldout_seed: int, seeds: list[int], variants: tuple[str, ...] = VARIANTS
) -> Errors:
    """Variant → seed → ``{"ade", "fde"}`` test errors of the controlled study's cache
    ``out`` (`synthetic_study`), over ``seeds`` but ``heldout_seed``."""
    errors: Errors = {}
    for variant in variants:
        for seed in seeds:
            path = out / run_file(variant, seed)
            if seed != heldout_seed and path.exists():
                result = torch.load(path, weights_only=False)
                errors.setdefault(variant, {})[seed] = {m: result[m] for m in ("ade", "fde")}
    return errors


def synthetic_subsets(out: Path, heldout_seed: int) -> dict[str, dict[str, Tensor]]:
    """Ranking → subset → ``(W,)`` mask of the controlled study's test samples: ``world``
    (the world's behaviour labels), ``cv`` and, once its run is cached, ``plain_heldout``
    (variant 0 of ``heldout_seed``). ``OUT/baselines.pt`` must exist."""
    from .synthetic import label_subsets

    baselines = torch.load(out / "baselines.pt", weights_only=False)
    subsets = {
        "world": label_subsets(baselines["labels"]),
        "cv": tail_subsets(baselines["cv1"][1], PERCENTS),
    }
    heldout = out / run_file("0", heldout_seed)
    if heldout.exists():
        plain = torch.load(heldout, weights_only=False)["fde"]
        subsets["plain_heldout"] = tail_subsets(plain, PERCENTS)
    return subsets


def synthetic_rows(
    out: Path, heldout_seed: int, seeds: list[int], budget: str = HALF_PASS
) -> list[dict[str, object]]:
    """The rows of the controlled study's cache ``out`` (`synthetic_errors`) under the
    rankings of `synthetic_subsets`."""
    if not (out / "baselines.pt").exists():
        return []
    errors = synthetic_errors(out, heldout_seed, seeds)
    return study_rows("synthetic", errors, synthetic_subsets(out, heldout_seed), budget=budget)


def shared_cap(out: Path) -> int:
    """The cap (the budget's ``epochs``) that every run cached in ``out`` shares."""
    (cap,) = shared_budget(out, ("epochs",), concept="cap")
    return int(cap)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--eth-ucy", type=Path, required=True, help="eth_ucy_benchmark's --out, half-pass budget"
    )
    parser.add_argument(
        "--synthetic", type=Path, default=None, help="synthetic_study's --out (optional)"
    )
    parser.add_argument(
        "--synthetic-converged",
        type=Path,
        default=None,
        help="synthetic_study --converged's --out (optional)",
    )
    parser.add_argument(
        "--eth-ucy-converged",
        type=Path,
        default=None,
        help="eth_ucy_benchmark --converged's --out (optional): the converged rows and curves",
    )
    parser.add_argument(
        "--synthetic-earlier-cap",
        type=Path,
        default=None,
        help="with --synthetic-converged: the world's runs at the shorter cap they replace "
        "(optional): their rows (budget cap_N), kept epochs, curves and ablation",
    )
    parser.add_argument(
        "--synthetic-superseded",
        type=Path,
        default=None,
        help="with --synthetic-earlier-cap: the world's runs of an earlier patience at that cap, "
        "which its runs through every pass check (every_pass)",
    )
    parser.add_argument("--heldout-seed", type=int, default=5)
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args(argv)
    if args.synthetic_earlier_cap is not None and args.synthetic_converged is None:
        parser.error("--synthetic-earlier-cap is shown beside --synthetic-converged's runs")
    if args.synthetic_superseded is not None and args.synthetic_earlier_cap is None:
        parser.error("--synthetic-superseded is checked against --synthetic-earlier-cap's runs")
    rows = eth_ucy_rows(args.eth_ucy, args.heldout_seed, args.seeds)
    if args.synthetic is not None:
        rows += synthetic_rows(args.synthetic, args.heldout_seed, args.seeds)
    seeds = [s for s in args.seeds if s != args.heldout_seed]
    epochs = "### Half-pass budget\n\n" + selected_epochs(
        scene_folders(args.eth_ucy).values(), seeds, VARIANTS
    )
    panels: dict[str, Path] = {}
    per_seed: dict[str, Means] = {}
    if args.eth_ucy_converged is not None:
        converged = args.eth_ucy_converged
        rows += eth_ucy_rows(converged, args.heldout_seed, args.seeds, budget=CONVERGED)
        panels |= scene_folders(converged)
        per_seed[DATASET_NAMES["eth_ucy"]] = eth_ucy_means(converged, list(SCENES), seeds)
        epochs += "\n### Converged budget\n\n" + selected_epochs(panels.values(), seeds, VARIANTS)
    worlds: dict[str, Path] = {}  # budget → the world's runs of it
    if args.synthetic_converged is not None:
        worlds[CONVERGED] = args.synthetic_converged
    if args.synthetic_earlier_cap is not None:
        worlds[f"cap_{shared_cap(args.synthetic_earlier_cap)}"] = args.synthetic_earlier_cap
    from .ablation import ABLATED, ablation_rows, write_ablation  # it builds on this module

    for budget, world in worlds.items():
        rows += synthetic_rows(world, args.heldout_seed, args.seeds, budget=budget)
        ablation = ablation_rows(world, args.heldout_seed, args.seeds, budget=budget)
        name = "study_ablation" if budget == CONVERGED else f"study_ablation_{budget}"
        for path in write_ablation(ablation, args.out, name=name):
            print(f"wrote {path}")
        words = budget.replace("_", " ")
        at = "" if budget == CONVERGED else f", {words}"
        panels[f"generated world{at}"] = world
        per_seed[DATASET_NAMES["synthetic"] + at] = world_means(world, seeds)
        kept = selected_epochs([world], seeds, (*VARIANTS, *ABLATED))
        epochs += f"\n### {words.capitalize()} budget, generated world\n\n" + kept
    if args.synthetic_superseded is not None:
        from .every_pass import write_every_pass  # it builds on this module

        earlier, superseded = args.synthetic_earlier_cap, args.synthetic_superseded
        for path in write_every_pass(earlier, superseded, args.seeds, args.out):
            print(f"wrote {path}")
    (args.out / "study_seeds.md").write_text(seed_markdown(per_seed))
    curves = plot_curves(panels, args.out / "study_curves.png", seeds=seeds)
    if curves is not None:
        print(f"wrote {curves}")
    for path in write_study(rows, args.out):
        print(f"wrote {path}")
    (args.out / "study_epochs.md").write_text(epochs)
    selections = [("Half-pass budget", args.eth_ucy)]
    if args.eth_ucy_converged is not None:
        selections.append(("Converged budget", args.eth_ucy_converged))
    text = ""
    for title, out in selections:
        changes = val_changes(out, list(SCENES), list(VARIANTS[1:]), seeds)
        chosen = choose(changes) if changes else ""
        text += f"### {title}\n\n" + selection_markdown(changes, chosen) + "\n"
        print(f"{title}: " + (f"chose {chosen}" if chosen else "no option to choose yet"))
    (args.out / "study_selection.md").write_text(text)
