"""The Performance page's tables of the reference predictor, from the committed measurements.

``python benchmarks/predictor_tables.py`` reads the outputs kept in
``docs/performance/predictor/`` (of `profile_run.py`, `bench_sail_training.py` and
`bench_sail_inference.py`, run side by side on two commits, each file named
``KIND_COMMIT[_RUN].txt``) and writes ``docs/performance/predictor_tables.md``, whose sections
the page includes, and the bar chart ``predictor_throughput.png`` beside it;
``tests/docs/test_generated.py`` fails when the committed tables differ from what this writes.
Nothing is timed here.
"""

from __future__ import annotations

import re
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MEASURED = ROOT / "docs" / "performance" / "predictor"
TABLES = ROOT / "docs" / "performance" / "predictor_tables.md"
BEFORE, AFTER = "ba74e03", "a46f05b"

_ROW = re.compile(r"^\| (?P<phase>[^|]+?) \| \**(?P<seconds>[\d.]+)\** \|")
_THROUGHPUT = re.compile(
    r"batch (?P<batch>\d+) .*?: (?P<label>full SAIL(?:, FDCL on the key)?) (?P<full>\d+) "
    r"samples/s \| plain predictor (?P<plain>\d+) samples/s"
)
_BF16 = re.compile(
    r"batch (?P<batch>\d+) .*?bf16 autocast (?P<bf16>\d+) samples/s \| float32 (?P<fp32>\d+)"
)
_INFERENCE = re.compile(r"SAIL inference, 12 agents.*?: ours (?P<ms>[\d.]+) ms")
_ATTACHED = re.compile(r"inside a full Trainer: ours [\d.]+ ms \| .*? ratio (?P<ratio>[\d.]+)")


def phases(path: Path) -> dict[str, float]:
    """Phase → seconds of one `profile_run.py` output."""
    rows = {}
    for line in path.read_text().splitlines():
        match = _ROW.match(line)
        if match and match["phase"] not in ("phase", "---"):
            rows[match["phase"].strip("*")] = float(match["seconds"])
    return rows


def phase_table(kind: str, merge: dict[str, tuple[str, ...]] | None = None) -> str:
    """Both commits' phases side by side (every run of each), the whole process with the
    ratio of the means. ``merge`` sums phases under one name."""
    runs = {
        commit: [phases(path) for path in sorted(MEASURED.glob(f"{kind}_{commit}_*.txt"))]
        for commit in (BEFORE, AFTER)
    }
    names = [name for name in runs[BEFORE][0] if name != "whole process"]
    merge = merge or {}
    merged = {part for parts in merge.values() for part in parts}
    shown = [name for name in names if name not in merged] + list(merge)

    def seconds(run: dict[str, float], name: str) -> float:
        return sum(run.get(part, 0.0) for part in merge.get(name, (name,)))

    lines = [f"| Phase | `{BEFORE}` | `{AFTER}` |", "| --- | ---: | ---: |"]
    for name in shown:
        cells = [", ".join(f"{seconds(r, name):.1f}" for r in runs[c]) + " s" for c in runs]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    wholes = {c: [r["whole process"] for r in runs[c]] for c in runs}
    ratio = statistics.mean(wholes[BEFORE]) / statistics.mean(wholes[AFTER])
    cells = [", ".join(f"{w:.1f}" for w in wholes[c]) + " s" for c in runs]
    lines.append(f"| **whole process** | **{cells[0]}** | **{cells[1]}** ({ratio:.1f}×) |")
    return "\n".join(lines) + "\n"


def throughput() -> dict[str, dict[tuple[int, str], int]]:
    """Commit → (batch, configuration) → samples/s, each commit's own training benchmark."""
    measured: dict[str, dict[tuple[int, str], int]] = {}
    for commit in (BEFORE, AFTER):
        rows: dict[tuple[int, str], int] = {}
        for line in (MEASURED / f"train_bench_{commit}.txt").read_text().splitlines():
            match = _THROUGHPUT.search(line)
            if match:
                batch = int(match["batch"])
                rows[batch, match["label"]] = int(match["full"])
                rows.setdefault((batch, "plain predictor"), int(match["plain"]))
        measured[commit] = rows
    return measured


def throughput_table() -> str:
    """Samples/s per batch size, each commit's own training benchmark, and their ratio."""
    measured = throughput()
    lines = [f"| Batch | | `{BEFORE}` | `{AFTER}` | ratio |", "| --- | --- | ---: | ---: | ---: |"]
    for key, before in measured[BEFORE].items():
        after = measured[AFTER][key]
        lines.append(
            f"| {key[0]} | {key[1]} | {before:,} samples/s | {after:,} samples/s | "
            f"{after / before:.2f}× |"
        )
    return "\n".join(lines) + "\n"


def plot_throughput(path: Path) -> Path:
    """The throughput table as grouped bars: per (batch, configuration), both commits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measured = throughput()
    keys = list(measured[BEFORE])
    figure, axis = plt.subplots(figsize=(7.5, 3.2))
    for offset, commit in ((-0.2, BEFORE), (0.2, AFTER)):
        values = [measured[commit][key] for key in keys]
        axis.bar([i + offset for i in range(len(keys))], values, width=0.4, label=commit)
    axis.set_xticks(range(len(keys)), [f"{label}\nbatch {b}" for b, label in keys], fontsize=7)
    axis.set_ylabel("training samples/s")
    axis.set_title("The reference predictor's training step, side by side", fontsize=10)
    axis.legend(title="commit", fontsize=8)
    axis.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def bf16_table() -> str:
    """Full SAIL under bfloat16 autocast against float32, the same run."""
    lines = ["| Batch | bf16 autocast | float32 | bf16 slower by |", "| --- | ---: | ---: | ---: |"]
    for line in (MEASURED / f"train_bench_{AFTER}.txt").read_text().splitlines():
        match = _BF16.search(line)
        if match:
            bf16, fp32 = int(match["bf16"]), int(match["fp32"])
            lines.append(
                f"| {match['batch']} | {bf16:,} samples/s | {fp32:,} samples/s | "
                f"{fp32 / bf16:.1f}× |"
            )
    return "\n".join(lines) + "\n"


def inference_table() -> str:
    """The 12-agent scene's inference time, both commits, and the training modules' cost."""
    times, attached = {}, {}
    for commit in (BEFORE, AFTER):
        text = (MEASURED / f"infer_bench_{commit}.txt").read_text()
        times[commit] = float(_INFERENCE.search(text)["ms"])  # type: ignore[index]
        attached[commit] = float(_ATTACHED.search(text)["ratio"])  # type: ignore[index]
    return (
        f"| Comparison | `{BEFORE}` | `{AFTER}` | Target |\n| --- | ---: | ---: | --- |\n"
        f"| bare predictor | {times[BEFORE]:.2f} ms | {times[AFTER]:.2f} ms | ≤ 5 ms |\n"
        f"| against the paper's 18 ms on an RTX 3090 | {times[BEFORE] / 18:.2f} | "
        f"{times[AFTER] / 18:.2f} | ≤ 1.0 |\n"
        f"| bare predictor against the same call on a full `Trainer`'s predictor | "
        f"{attached[BEFORE]:.3f} | {attached[AFTER]:.3f} | ≈ 1.0 |\n"
    )


def _section(name: str, text: str) -> str:
    return f"<!-- --8<-- [start:{name}] -->\n{text}<!-- --8<-- [end:{name}] -->\n"


def tables() -> str:
    """The whole generated file."""
    return "\n".join(
        [
            _section("run", phase_table("run")),
            _section(
                "epoch",
                phase_table(
                    "epoch",
                    {
                        "set-up, attributes, checkpoint, start-up": (
                            "set-up: trainer",
                            "data: attributes and scenes",
                            "writing results",
                            "start-up and the rest",
                        )
                    },
                ),
            ),
            _section("throughput", throughput_table()),
            _section("bf16", bf16_table()),
            _section("inference", inference_table()),
        ]
    )


def main() -> None:
    TABLES.write_text(tables())
    print(f"wrote {TABLES.relative_to(ROOT)}", file=sys.stderr)
    plot = plot_throughput(TABLES.parent / "predictor_throughput.png")
    print(f"wrote {plot.relative_to(ROOT)}", file=sys.stderr)


if __name__ == "__main__":
    main()
