"""Two sets of cached ETH/UCY runs at the same budget, side by side: is the newer as accurate?

``python -m examples.sail.studies.equal_budget BEFORE AFTER`` (two ``--out`` folders of
`eth_ucy_benchmark`, e.g. ``results/eth_ucy_modes results/eth_ucy_once_per_window``)

For each variant both sets have, per set: the AVG over the five scenes (as the ETH/UCY tables
report it) of the test best-of-20 minADE/minFDE, minFDE_1 and the validation minFDE of the
kept epoch, as the mean over the seeds both sets have and the range of the seeds' AVGs, and
how many runs kept their last epoch. A later set is "as accurate" where its mean lies within
the earlier set's range or below it. Nothing is trained; the table is Markdown on stdout.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch

from ..data.eth_ucy import SCENES
from .run_cache import last_epoch_kept

__all__ = ["equal_budget_markdown", "run_metrics"]

METRICS = {"ade": "minADE", "fde": "minFDE", "fde1": "minFDE_1", "val": "val minFDE"}


def run_metrics(path: Path) -> dict[str, float]:
    """The mean test errors of one cached run, its validation minFDE and its kept epoch."""
    result = torch.load(path, weights_only=False)
    metrics = {name: float(result[name].mean()) for name in ("ade", "fde", "fde1")}
    metrics["val"] = float(result["val_fde"])
    metrics["last"] = float(last_epoch_kept(result))
    return metrics


def _seeds(folder: Path, variant: str) -> set[int]:
    """The seeds of ``variant`` cached for every scene."""
    per_scene = [
        {int(path.stem.split("-s")[1]) for path in (folder / scene).glob(f"{variant}-s*.pt")}
        for scene in SCENES
    ]
    return set.intersection(*per_scene)


def equal_budget_markdown(before: Path, after: Path, variants: tuple[str, ...] = ("0", "F")) -> str:
    """The comparison table (see the module docstring)."""
    lines = [
        "| Variant | Runs | "
        + " | ".join(f"AVG {label}" for label in METRICS.values())
        + " | kept epoch = last |",
        "| --- | --- | " + " | ".join("---" for _ in METRICS) + " | --- |",
    ]
    for variant in variants:
        seeds = sorted(_seeds(before, variant) & _seeds(after, variant))
        if not seeds:
            continue
        for name, folder in (("before", before), ("after", after)):
            runs = {
                (scene, seed): run_metrics(folder / scene / f"{variant}-s{seed}.pt")
                for scene in SCENES
                for seed in seeds
            }
            cells = []
            for metric in METRICS:
                averages = [
                    statistics.mean(runs[s, seed][metric] for s in SCENES) for seed in seeds
                ]
                cells.append(
                    f"{statistics.mean(averages):.3f} [{min(averages):.3f}, {max(averages):.3f}]"
                )
            last = sum(int(run["last"]) for run in runs.values())
            lines.append(
                f"| `{variant}` {name} | {len(SCENES)} × {len(seeds)} | "
                + " | ".join(cells)
                + f" | {last}/{len(runs)} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path, help="eth_ucy_benchmark --out of the earlier runs")
    parser.add_argument("after", type=Path, help="eth_ucy_benchmark --out of the later runs")
    parser.add_argument("--variants", nargs="+", default=["0", "F"])
    args = parser.parse_args(argv)
    print(equal_budget_markdown(args.before, args.after, tuple(args.variants)), end="")


if __name__ == "__main__":
    main()
