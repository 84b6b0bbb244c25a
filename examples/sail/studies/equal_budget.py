"""Two sets of cached ETH/UCY runs at the same budget, side by side: is the newer as accurate?

``python -m examples.sail equal-budget BEFORE AFTER`` (two ``--out`` folders of
`eth_ucy_benchmark`, e.g. ``results/eth_ucy_modes results/eth_ucy_once_per_window``);
``--choices results/eth_ucy_choices --write docs/results/predictor_accuracy.md`` writes the
Performance page's snippet, with the settings compared on validation (`choices_markdown`)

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
from .run_cache import last_epoch_kept, run_file, run_of

__all__ = ["CHOICES", "choices_markdown", "equal_budget_markdown", "run_metrics"]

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
        {run_of(path)[1] for path in (folder / scene).glob(f"{variant}-s*.pt")} for scene in SCENES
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
                (scene, seed): run_metrics(folder / scene / run_file(variant, seed))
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


# the settings compared on validation while the predictor was made faster, as folders of
# results/eth_ucy_choices (full SAIL, seeds 0 and 1, the first four scenes, half-pass budget)
CHOICES = {
    "whole_windows": "batches of whole windows",
    "random_targets": "batches of random targets",
    "runs_of_2": "runs of at most 2 targets of a window",
    "runs_of_4": "runs of at most 4 targets of a window",
    "whole_windows_with_step": "whole windows, the neighbour's last step in its pose",
    "runs_of_4_with_step": "runs of at most 4, the neighbour's last step in its pose",
    "whole_windows_batch_128": "whole windows in batches of 128, the learning rate × 2",
}
CHOICE_SCENES = ("eth", "hotel", "univ", "zara1")


def choices_markdown(root: Path, variant: str = "F") -> str:
    """The validation minFDE of the kept epoch of every run under ``root``'s `CHOICES`
    folders: the mean over the seeds per scene, and over every run."""
    lines = [
        "| Setting | Runs | " + " | ".join(CHOICE_SCENES) + " | mean |",
        "| --- | --- | " + " | ".join("---" for _ in CHOICE_SCENES) + " | --- |",
    ]
    for folder, label in CHOICES.items():
        runs = {
            scene: [
                run_metrics(path)["val"]
                for path in sorted((root / folder / scene).glob(f"{variant}-s*.pt"))
            ]
            for scene in CHOICE_SCENES
        }
        every = [value for values in runs.values() for value in values]
        if not every:
            continue
        cells = [f"{statistics.mean(v):.3f}" if v else "–" for v in runs.values()]
        lines.append(
            f"| {label} | {len(every)} | "
            + " | ".join(cells)
            + f" | {statistics.mean(every):.3f} |"
        )
    return "\n".join(lines) + "\n"


def _section(name: str, text: str) -> str:
    return f"<!-- --8<-- [start:{name}] -->\n{text}<!-- --8<-- [end:{name}] -->\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path, help="eth_ucy_benchmark --out of the earlier runs")
    parser.add_argument("after", type=Path, help="eth_ucy_benchmark --out of the later runs")
    parser.add_argument("--variants", nargs="+", default=["0", "F"])
    parser.add_argument(
        "--choices", type=Path, default=None, help="a folder of CHOICES runs to tabulate too"
    )
    parser.add_argument(
        "--write", type=Path, default=None, help="write the tables here as snippet sections"
    )
    args = parser.parse_args(argv)
    text = _section("equal", equal_budget_markdown(args.before, args.after, tuple(args.variants)))
    if args.choices is not None:
        text += "\n" + _section("choices", choices_markdown(args.choices))
    if args.write is None:
        print(text, end="")
    else:
        args.write.write_text(text)
