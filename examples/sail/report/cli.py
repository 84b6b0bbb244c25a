"""``python -m examples.sail report RUN_OR_FILE [RUN_OR_FILE ...] --out DIR [--title T]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from .predictions import PREDICTIONS, RunPredictions
from .write import write_report


def main(argv: list[str] | None = None) -> None:
    """Compare saved runs: ``RUN_OR_FILE [RUN_OR_FILE ...] --out DIR [--title T]``."""
    parser = argparse.ArgumentParser(
        description="Write the long-tail evaluation report of one or more runs side by side.",
    )
    parser.add_argument(
        "runs",
        nargs="+",
        type=Path,
        metavar="RUN_OR_FILE",
        help=f"a {PREDICTIONS} file or a run folder holding one; the first is compared to the rest",
    )
    parser.add_argument("--out", type=Path, required=True, help="the report folder")
    parser.add_argument("--title", default="SAIL long-tail evaluation")
    parser.add_argument(
        "--error-horizon",
        type=float,
        default=None,
        help="seconds that the prediction-error table evaluates (default: the full horizon)",
    )
    args = parser.parse_args(argv)
    paths = [run / PREDICTIONS if run.is_dir() else run for run in args.runs]
    for path in paths:
        if not path.is_file():
            parser.error(f"{path} does not exist")
    try:
        runs = [RunPredictions.load(path) for path in paths]
        report = write_report(args.out, runs, args.title, args.error_horizon)
    except ValueError as error:
        parser.error(str(error))
    print(report)
