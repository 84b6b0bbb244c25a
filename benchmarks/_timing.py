"""Side-by-side median timing used by every benchmark script."""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import time
from collections.abc import Callable


def median_seconds(fn: Callable[[], object], repeats: int = 7, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def interleaved_medians(
    ours: Callable[[], object], baseline: Callable[[], object], repeats: int = 15, warmup: int = 2
) -> tuple[float, float]:
    """Median wall times of ``ours()`` and ``baseline()``, run alternately so drift hits both."""
    for _ in range(warmup):
        ours()
        baseline()
    ours_times, baseline_times = [], []
    for _ in range(repeats):
        for fn, times in ((ours, ours_times), (baseline, baseline_times)):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    return statistics.median(ours_times), statistics.median(baseline_times)


# a line `report` prints, read back by component_tables.py and compare.py
REPORT_LINE = re.compile(
    r"^(?P<name>.+?): ours (?P<ours>[\d.]+) ms \| (?P<baseline>.+?) (?P<theirs>[\d.]+) ms \| "
    r"ratio (?P<ratio>[\d.]+) \(bar (?P<bar>.*)\)$"
)


def report(name: str, ours: float, baseline: float, baseline_name: str, bar: str) -> None:
    """Print one comparison line: our time, the baseline's, their ratio and the bar it must meet."""
    print(
        f"{name}: ours {ours * 1e3:.2f} ms | {baseline_name} {baseline * 1e3:.2f} ms | "
        f"ratio {ours / baseline:.3f} (bar {bar})",
        flush=True,
    )


def cpu_name() -> str:
    """``lscpu``'s model name, with whether the CPU has AMX (bf16 matrix units)."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown CPU"
    model = next(
        (line.split(":", 1)[1].strip() for line in text.splitlines() if "Model name" in line),
        "unknown CPU",
    )
    amx = "amx_bf16" in text
    return f"{model} ({'with' if amx else 'without'} AMX), {os.cpu_count()} cores"


def commit() -> str:
    """The checkout's commit (short hash, ``+`` when the tree has uncommitted changes)."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], check=False).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+" if dirty else "")
