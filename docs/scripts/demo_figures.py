"""The demo's plots and figures on the Report and Model pages, from one run of the demo.

Usage: ``python docs/scripts/demo_figures.py [--work runs/docs]``. It runs ``python -m
examples.sail demo`` twice in ``--work`` (``demo/``, then ``demo-no-refit/`` with
``--mode-refit-epochs 0``; a finished run there is reused, as the demo reuses its own), copies
the first run's report plots to ``docs/images/sail/``, the report tables the pages quote to
``results/demo/`` with where they come from (``source.json``: the commit, the CPU, the
threads, the commands and the plots' digests), and writes ``docs/results/demo_figures.md``
from those tables, the snippets that the pages include. ``tests/docs/test_generated.py``
fails when the snippets differ from what `figures_markdown` writes from ``results/demo/`` or
a committed plot is not the one the source names. Nothing is timed.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results" / "demo"
IMAGES = ROOT / "docs" / "images" / "sail"
SNIPPETS = ROOT / "docs" / "results" / "demo_figures.md"
PLOTS = ("error_vs_tail.png", "risk_horizon_heatmap.png", "worst_cases.png", "efc_stability.png")
TABLES = ("overall.csv", "mode_ranking.csv", "by_category.csv")
RUNS = {"demo": [], "demo-no-refit": ["--mode-refit-epochs", "0"]}
MODEL, BASELINE = "SAIL", "Constant velocity"


def digest(path: Path) -> str:
    """The file's SHA-256 (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def run_figures(tables: Path) -> dict[str, float]:
    """One run's quoted figures from its report tables (``overall.csv``, ``mode_ranking.csv``,
    ``by_category.csv``): SAIL's and constant velocity's minFDE_1 and MR_1 (final step), the
    minFDE of all K modes at the last horizon, the scorer's cross-entropy at the best mode, the
    share whose best mode is the most probable, K and the sample count."""
    overall = {
        (row["model"], row["metric"]): float(row["value"]) for row in _rows(tables / TABLES[0])
    }
    (ranking,) = [row for row in _rows(tables / TABLES[1]) if row["model"] == MODEL]
    categories = [row for row in _rows(tables / TABLES[2]) if row["category"] == "All"]
    last = max(float(row["horizon_s"]) for row in categories)
    at_last = {
        row["model"]: float(row["value"])
        for row in categories
        if float(row["horizon_s"]) == last and row["metric"] == "minFDE"
    }
    return {
        "samples": int(ranking["count"]),
        "modes": int(ranking["K"]),
        "cross_entropy": float(ranking["cross_entropy"]),
        "best_first": float(ranking["best_first"]),
        "fde1": overall[(MODEL, "minFDE_1")],
        "cv_fde1": overall[(BASELINE, "minFDE_1")],
        "mr1": overall[(MODEL, "MR_1_final")],
        "cv_mr1": overall[(BASELINE, "MR_1_final")],
        "horizon_s": last,
        "fde_all_modes": at_last[MODEL],
        "cv_fde_last": at_last[BASELINE],
    }


def _ranking(figures: dict[str, float]) -> str:
    """Cross-entropy, share ranked first and minFDE_1 of one run, in words."""
    modes = figures["modes"]
    return (
        f"cross-entropy at the best mode {figures['cross_entropy']:.2f} "
        f"(${figures['cross_entropy'] / math.log(modes):.2f} \\log K$), the best mode ranked "
        f"first in {100 * figures['best_first']:.1f} % ({figures['best_first'] * modes:.1f}× "
        f"chance) and minFDE$_1$ {figures['fde1']:.2f} m"
    )


def figures_markdown(results: Path = RESULTS) -> str:
    """The pages' snippets (``report`` and ``scorer``) from ``results``: each run's tables in
    its own folder and ``source.json``."""
    source = json.loads((results / "source.json").read_text())
    refit, no_refit = (run_figures(results / name) for name in RUNS)
    threads = f"{source['threads']} thread{'' if source['threads'] == '1' else 's'}"
    provenance = (
        f"From `bash scripts/demo.sh` at commit `{source['commit']}` on {source['cpu']}, "
        f"{threads}, written by `docs/scripts/demo_figures.py`."
    )
    report = (
        f"Measured on that run ({refit['samples']} `mini_val` samples): the "
        f"$K = {refit['modes']}$ modes cover the futures (minFDE over all modes "
        f"{refit['fde_all_modes']:.2f} m against constant velocity's "
        f"{refit['cv_fde_last']:.2f} m at {refit['horizon_s']:g} s), and the mode scorer ranks "
        f"them: the best mode is the most probable in {100 * refit['best_first']:.1f} % of the "
        f"samples (chance is {100 / refit['modes']:.0f} %), the cross-entropy at the best mode "
        f"is {refit['cross_entropy']:.2f} (${refit['cross_entropy'] / math.log(refit['modes']):.2f}"
        f" \\log K$), and minFDE$_1$ is {refit['fde1']:.2f} m against constant velocity's "
        f"{refit['cv_fde1']:.2f} m (MR$_1$ {refit['mr1']:.2f} against {refit['cv_mr1']:.2f}). "
        + provenance
    )
    scorer = (
        f"On the demo's {refit['samples']} `mini_val` samples ($K = {refit['modes']}$; uniform "
        f"probabilities give $\\log K$ and chance $1/K$), with the refit: {_ranking(refit)}, "
        f"against constant velocity's {refit['cv_fde1']:.2f} m. Without it "
        f"(`--mode-refit-epochs 0`, joint training only): {_ranking(no_refit)}. " + provenance
    )
    return "".join(
        f"<!-- --8<-- [start:{name}] -->\n{text}\n<!-- --8<-- [end:{name}] -->\n"
        for name, text in (("report", report), ("scorer", scorer))
    )


def _environment() -> dict[str, str]:
    """The commit, the CPU and the threads, as the benchmarks name them."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import torch
    from _timing import commit, cpu_name

    return {"commit": commit(), "cpu": cpu_name(), "threads": str(torch.get_num_threads())}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("runs/docs"), help="where the runs go")
    args = parser.parse_args(argv)
    args.work = args.work.resolve()
    environment = _environment()  # before the plots are copied over tracked files
    commands = {}
    for name, flags in RUNS.items():
        command = [sys.executable, "-m", "examples.sail", "demo", "--out", str(args.work / name)]
        subprocess.run([*command, *flags], check=True, cwd=ROOT)
        commands[name] = " ".join(["python -m examples.sail demo", *flags])
    plots = args.work / "demo" / "report" / "plots"
    IMAGES.mkdir(parents=True, exist_ok=True)
    for name in PLOTS:
        shutil.copyfile(plots / name, IMAGES / name)
    for name in RUNS:
        (RESULTS / name).mkdir(parents=True, exist_ok=True)
        for table in TABLES:
            shutil.copyfile(args.work / name / "report" / "tables" / table, RESULTS / name / table)
    source = environment | {
        "commands": commands,
        "plots": {name: digest(IMAGES / name) for name in PLOTS},
    }
    (RESULTS / "source.json").write_text(json.dumps(source, indent=2) + "\n")
    SNIPPETS.write_text(figures_markdown())
    print(f"wrote {SNIPPETS.relative_to(ROOT)}, {len(PLOTS)} plots and results/demo/")


if __name__ == "__main__":
    main()
