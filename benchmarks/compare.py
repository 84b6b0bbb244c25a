"""One benchmark on two commits, side by side on this machine: the guard for a speed claim.

Usage::

    python benchmarks/compare.py BASE HEAD bench_amcl [--repeats 3] [-- ARGS...]

Each commit is checked out in its own worktree (under a temporary folder, removed at the end)
and ``benchmarks/NAME.py ARGS`` runs there with that worktree's library first on the path
(``PYTHONPATH=WORKTREE/src``), alternately (BASE, HEAD, BASE, HEAD, ...) so that drift in the
machine's speed hits both. Every figure a run prints is read: our time of each comparison line
(`_timing.report`'s ``NAME: ours X ms | ...``) and any ``LABEL: X s`` or ``LABEL: X ms``
line. Printed per figure: the median over the repetitions on BASE, on HEAD, and HEAD / BASE
(below 1: HEAD is faster), with the CPU. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _timing import REPORT_LINE, cpu_name

ROOT = Path(__file__).resolve().parents[1]
_FIGURE = re.compile(r"^(?P<name>[^:|]+): (?P<value>[\d.]+) (?P<unit>ms|s)\b")


def figures(output: str) -> dict[str, float]:
    """Name → milliseconds of every figure in one run's output."""
    found: dict[str, float] = {}
    for line in output.splitlines():
        line = line.strip()
        report = REPORT_LINE.match(line)
        if report:
            found[report["name"]] = float(report["ours"])
            continue
        figure = _FIGURE.match(line)
        if figure:
            scale = 1000.0 if figure["unit"] == "s" else 1.0
            found[figure["name"]] = float(figure["value"]) * scale
    return found


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.strip()


def run_once(worktree: Path, script: str, arguments: list[str]) -> dict[str, float]:
    environment = {**os.environ, "PYTHONPATH": str(worktree / "src")}
    out = subprocess.run(
        [sys.executable, f"{script}.py", *arguments],
        cwd=worktree / "benchmarks",
        env=environment,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    found = figures(out)
    if not found:
        raise SystemExit(f"{script} printed no figure on {worktree.name}:\n{out}")
    return found


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", help="the commit before (any git revision)")
    parser.add_argument("head", help="the commit after")
    parser.add_argument("script", help="a benchmark of benchmarks/, e.g. bench_amcl")
    parser.add_argument("--repeats", type=int, default=3, help="runs on each commit")
    argv = sys.argv[1:] if argv is None else argv
    ours, arguments = (
        (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    )
    args = parser.parse_args(ours)  # after "--": the script's own arguments
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    script = args.script.removesuffix(".py")
    commits = {name: _git("rev-parse", "--short", rev) for name, rev in
               (("base", args.base), ("head", args.head))}  # fmt: skip
    with tempfile.TemporaryDirectory() as folder:
        trees = {}
        try:
            for name, commit in commits.items():
                trees[name] = Path(folder) / f"{name}-{commit}"
                _git("worktree", "add", "--detach", str(trees[name]), commit)
            if not (trees["head"] / "benchmarks" / f"{script}.py").exists():
                raise SystemExit(f"benchmarks/{script}.py is not in {commits['head']}")
            runs: dict[str, list[dict[str, float]]] = {"base": [], "head": []}
            for repeat in range(args.repeats):
                for name in ("base", "head"):
                    runs[name].append(run_once(trees[name], script, arguments))
                    print(f"run {repeat + 1}/{args.repeats} on {commits[name]} done",
                          file=sys.stderr, flush=True)  # fmt: skip
        finally:
            for tree in trees.values():
                _git("worktree", "remove", "--force", str(tree))
    print(f"{script} {' '.join(arguments)}, {args.repeats} runs each, alternately, on "
          f"{cpu_name()}")  # fmt: skip
    print(f"| figure | {commits['base']} | {commits['head']} | ratio (head / base) |")
    print("| --- | ---: | ---: | ---: |")
    for name in runs["head"][0]:
        base = [run[name] for run in runs["base"] if name in run]
        head = [run[name] for run in runs["head"] if name in run]
        if not base:
            print(f"| {name} | (not in {commits['base']}) | {statistics.median(head):,.2f} ms | |")
            continue
        b, h = statistics.median(base), statistics.median(head)
        print(f"| {name} | {b:,.2f} ms | {h:,.2f} ms | {h / b:.3f} |")


if __name__ == "__main__":
    main()
