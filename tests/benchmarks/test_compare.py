"""benchmarks/compare.py: one benchmark on two commits, each in its own worktree with its own
library, and the ratio of their figures."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _compare() -> object:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("compare", ROOT / "benchmarks" / "compare.py")
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_every_figure_of_an_output_is_read_in_milliseconds() -> None:
    compare = _compare()
    out = (
        "AMCL N=256, torch 2.13\n"
        "AMCL vs MoCo: ours 80.66 ms | moco 282.42 ms | ratio 0.286 (bar <= 0.5)\n"
        "one process, 2 threads: 42.0 s, bank 1.91 GiB per process\n"
        "bank memory (float32): 244 MiB\n"
    )
    assert compare.figures(out) == {"AMCL vs MoCo": 80.66, "one process, 2 threads": 42000.0}


def _commit(repo: Path, milliseconds: float, message: str) -> str:
    (repo / "src" / "speed.py").write_text(f"MS = {milliseconds}\n")
    subprocess.run(["git", "add", "-A"], cwd=repo, check=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", message],
                   cwd=repo, check=True)  # fmt: skip
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, check=True,
                          capture_output=True, text=True).stdout.strip()  # fmt: skip


def test_each_commit_runs_with_its_own_library(tmp_path: Path, monkeypatch, capsys) -> None:
    """A benchmark whose figure is the library's constant: the table shows each commit's own
    figure and their ratio, and the worktrees are gone afterwards."""
    compare = _compare()
    repo = tmp_path / "repo"
    (repo / "src").mkdir(parents=True)
    (repo / "benchmarks").mkdir()
    (repo / "benchmarks" / "bench_toy.py").write_text(
        "import sys\nfrom speed import MS\n"
        "print(f'toy {sys.argv[1:]}: ours {MS} ms | base 1.0 ms | ratio {MS} (bar info)')\n"
    )
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True)
    base = _commit(repo, 40.0, "slow")
    head = _commit(repo, 10.0, "fast")
    monkeypatch.setattr(compare, "ROOT", repo)
    compare.main([base, head, "bench_toy", "--repeats", "2", "--", "x"])
    table = capsys.readouterr().out
    assert "| toy ['x'] | 40.00 ms | 10.00 ms | 0.250 |" in table
    assert f"| figure | {base} | {head} |" in table
    listed = subprocess.run(["git", "worktree", "list"], cwd=repo, check=True,
                            capture_output=True, text=True).stdout  # fmt: skip
    assert len(listed.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        compare.main([base, head, "bench_toy", "--repeats", "0"])
    assert "--repeats must be at least 1" in capsys.readouterr().err
