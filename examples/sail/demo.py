"""The main job: SAIL on a generated nuScenes-schema database, end to end, on a CPU.

``python -m examples.sail demo`` (what ``bash scripts/demo.sh`` runs)

1. Generates (once; it is cached) a small database in the nuScenes schema from a simulated,
   long-tailed traffic world (`nuscenes_schema.ensure_database`), so that everything below
   goes through nuscenes-devkit exactly as real data does.
2. Trains the SAIL predictor with every long-tail component for a few epochs (the paper's
   schedule shortened: warm-up and re-clustering scaled down with the epochs).
3. Evaluates the inference path on the mini_val split and writes the report (Markdown, CSV,
   plots) next to the constant-velocity baseline.

``--dataroot`` names where the generated database lives, or points at a real nuScenes folder
(one without the generator's stamp is never overwritten); ``--epochs`` and the other flags of
`train` apply.
"""

from __future__ import annotations

from pathlib import Path

from .report.evaluate import evaluate_run
from .training.cli import build_parser, run_training

DEFAULT_DATAROOT = Path("data/nuscenes-synthetic")
DEFAULT_OUT = Path("runs/demo")


def main(argv: list[str] | None = None) -> None:
    parser = build_parser(__doc__.splitlines()[0])
    parser.set_defaults(
        dataroot=DEFAULT_DATAROOT,
        out=DEFAULT_OUT,
        epochs=8,
        warmup_epochs=2,
        recluster_every=1,
        resume=True,  # a finished demo run is reused; delete runs/demo to train again
    )
    args = parser.parse_args(argv)
    if args.source == "nuscenes":
        from .data.nuscenes_schema import ensure_database, read_stamp

        # an empty place or an earlier generated database: (re)generate; else real data
        if not (args.dataroot / args.version).exists() or read_stamp(args.dataroot) is not None:
            ensure_database(args.dataroot, seed=0)
    run_training(args)
    print(f"\nreport: {evaluate_run(args.out)}")
