"""The Performance page's tables of the components, from the committed benchmark outputs.

``bash scripts/bench.sh`` keeps each benchmark's output in ``docs/performance/components/``
(``bench_NAME.txt``, its first line naming the CPU, torch, the commit and the date);
``python benchmarks/component_tables.py`` turns every comparison line (`_timing.report`'s
``NAME: ours X ms | BASELINE Y ms | ratio R (bar B)``) into a table row and keeps every other
line as printed, and writes ``docs/performance/component_tables.md``, one section per
benchmark, which the page includes. ``tests/docs/test_generated.py`` fails when the committed
tables differ from what this writes. Nothing is timed here.
"""

from __future__ import annotations

import sys
from pathlib import Path

from _timing import REPORT_LINE

ROOT = Path(__file__).resolve().parents[1]
MEASURED = ROOT / "docs" / "performance" / "components"
TABLES = ROOT / "docs" / "performance" / "component_tables.md"


def _milliseconds(text: str) -> str:
    value = float(text)
    return f"{value:,.0f} ms" if value >= 100 else f"{value:.3g} ms"


def section(path: Path) -> str:
    """One benchmark's output as its header, a table of its comparisons and its other lines."""
    header, *lines = path.read_text().splitlines()
    rows, other = [], []
    for line in lines:
        match = REPORT_LINE.match(line.strip())
        if match:
            rows.append(
                f"| {match['name']} | {_milliseconds(match['ours'])} | {match['baseline']}: "
                f"{_milliseconds(match['theirs'])} | **{float(match['ratio']):.3g}** | "
                f"{match['bar'].replace('<=', '≤').replace('>=', '≥')} |"
            )
        elif line.strip():
            other.append(line.rstrip())
    text = [f"`benchmarks/{path.stem}.py`, {header.lstrip('# ')}", ""]
    if rows:
        text += [
            "| Comparison | Ours | Baseline | Ratio | Bar |",
            "| --- | ---: | ---: | ---: | --- |",
        ]
        text += [*rows, ""]
    if other:
        text += ["```text", *other, "```", ""]
    return "\n".join(text)


def tables() -> str:
    """The whole generated file."""
    parts = []
    for path in sorted(MEASURED.glob("bench_*.txt")):
        name = path.stem.removeprefix("bench_")
        parts.append(
            f"<!-- --8<-- [start:{name}] -->\n{section(path)}<!-- --8<-- [end:{name}] -->\n"
        )
    return "\n".join(parts)


def main() -> None:
    TABLES.write_text(tables())
    print(f"wrote {TABLES.relative_to(ROOT)}", file=sys.stderr)


if __name__ == "__main__":
    main()
