"""The SAIL example's one entry point: ``python -m examples.sail COMMAND [FLAGS]``.

``python -m examples.sail`` lists the commands; ``python -m examples.sail COMMAND --help`` gives
a command's flags. ``python -m examples.sail.train``, ``.evaluate`` and ``.eth_ucy_benchmark``
are aliases of ``train``, ``evaluate`` and ``benchmark`` with the same flags, so that an old command
line (e.g. the one a timing of an older commit ran) still runs.
"""

from __future__ import annotations

import importlib
import sys

# command -> the module whose ``main(argv)`` runs it (imported only when chosen: the studies
# need matplotlib and scipy, the nuScenes source nuscenes-devkit)
COMMANDS = {
    "demo": "examples.sail.demo",
    "train": "examples.sail.training.cli",
    "evaluate": "examples.sail.report.evaluate",
    "report": "examples.sail.report.cli",
    "benchmark": "examples.sail.studies.eth_ucy_runs",
    "synthetic-study": "examples.sail.studies.synthetic",
    "study": "examples.sail.studies.study",
    "equal-budget": "examples.sail.studies.equal_budget",
}

SUMMARIES = {
    "demo": "the main job: generate a nuScenes-schema world, train, evaluate, report",
    "train": "train the SAIL predictor on nuScenes or ETH/UCY",
    "evaluate": "predict a trained run's evaluation split and write its report",
    "report": "compare saved runs in one report",
    "benchmark": "the ETH/UCY leave-one-out study's runs (cached per run)",
    "synthetic-study": "the generated world's study runs (cached per run)",
    "study": "rebuild the study's tables and plots from the committed results",
    "equal-budget": "compare two ETH/UCY study folders trained at an equal budget",
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {SUMMARIES[name]}" for name in COMMANDS]
    return (
        "usage: python -m examples.sail COMMAND [FLAGS]   (COMMAND --help for its flags)\n\n"
        "commands:\n" + "\n".join(lines)
    )


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    command, flags = argv[0], argv[1:]
    if command not in COMMANDS:
        raise SystemExit(f"unknown command {command!r}\n\n{usage()}")
    run = importlib.import_module(COMMANDS[command]).main
    # argparse names the program after argv[0]: the command's --help shows how it was called
    program, sys.argv[0] = sys.argv[0], f"python -m examples.sail {command}"
    try:
        run(flags)
    finally:
        sys.argv[0] = program


if __name__ == "__main__":
    main()
