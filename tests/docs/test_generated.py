"""The docs' generated snippets are what their scripts write from the committed results: a
figure on a results or performance page cannot drift from its source."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from examples.sail.studies.equal_budget import (
    _section,
    choices_markdown,
    equal_budget_markdown,
)
from examples.sail.studies.study import main as study_main

ROOT = Path(__file__).resolve().parents[2]
RESULTS, DOCS = ROOT / "results", ROOT / "docs"


def _script(path: Path) -> object:
    """The script at ``path`` as a module."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def _benchmark_script(name: str) -> object:
    """``benchmarks/NAME.py`` as a module (its folder on the path, for ``_timing``)."""
    folder = str(ROOT / "benchmarks")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return _script(ROOT / "benchmarks" / f"{name}.py")


def _predictor_tables() -> object:
    return _benchmark_script("predictor_tables")


def test_the_performance_tables_are_the_committed_measurements() -> None:
    tables = _predictor_tables()
    assert (DOCS / "performance" / "predictor_tables.md").read_text() == tables.tables()


def test_the_component_tables_are_the_committed_benchmark_outputs() -> None:
    text = _benchmark_script("component_tables").tables()
    assert (DOCS / "performance" / "component_tables.md").read_text() == text
    for name in ("amcl", "fdcl", "efc", "efc_scale", "attributes", "augment"):
        assert f"[start:{name}]" in text, name  # every section the pages include
    assert text.count("| **") >= 12  # the comparison lines became table rows


def test_the_accuracy_tables_are_the_committed_runs() -> None:
    expected = _section(
        "equal",
        equal_budget_markdown(RESULTS / "eth_ucy_modes", RESULTS / "eth_ucy_once_per_window"),
    )
    expected += "\n" + _section("choices", choices_markdown(RESULTS / "eth_ucy_choices"))
    assert (DOCS / "results" / "predictor_accuracy.md").read_text() == expected


def _study_command() -> list[str]:
    """The arguments (after ``study``) of the study command that the study page gives, its
    paths from the repository's root."""
    import re
    import shlex

    page = (DOCS / "results" / "study.md").read_text().replace("\\\n", " ")
    (command,) = re.findall(r"^python -m examples\.sail study (.+)$", page, re.M)
    return [arg if arg.startswith("--") else str(ROOT / arg) for arg in shlex.split(command)]


def test_the_study_script_rebuilds_the_tables_with_the_study_pages_command() -> None:
    """scripts/study.sh's table rebuild is the command the study page gives (and the docs
    test runs)."""
    import re
    import shlex

    script = (ROOT / "scripts" / "study.sh").read_text().replace("\\\n", " ")
    (command,) = re.findall(r"^ +\.venv/bin/python -m examples\.sail study (.+)$", script, re.M)
    assert [str(ROOT / a) if not a.startswith("--") else a for a in shlex.split(command)] == (
        _study_command()
    )


@pytest.mark.slow
def test_the_study_tables_are_the_committed_runs(tmp_path: Path) -> None:
    """`study.csv`, its tables, the kept epochs and the validation choice, rebuilt by the
    study page's own command from ``results/`` (the plot is left out: a PNG is not byte-stable
    across matplotlib builds)."""
    arguments = _study_command()
    assert arguments[-2:] == ["--out", str(DOCS / "results")]
    study_main([*arguments[:-1], str(tmp_path)])
    names = ("study.csv", "study_tables.md", "study_headline.md", "study_epochs.md")
    names += ("study_selection.md", "study_ablation.csv", "study_ablation.md", "study_seeds.md")
    names += ("study_every_pass.md", "study_ablation_cap_48.csv", "study_ablation_cap_48.md")
    written = sorted(p.name for p in tmp_path.iterdir() if p.suffix in (".md", ".csv"))
    assert set(names) <= set(written)
    for name in written:  # every text file the command writes is the committed one
        assert (tmp_path / name).read_text() == (DOCS / "results" / name).read_text(), name


def test_a_changed_measurement_changes_the_tables(tmp_path: Path, monkeypatch) -> None:
    """The comparison can fail: the tables follow the measurement files."""
    tables = _predictor_tables()
    measured = tmp_path / "predictor"
    measured.mkdir()
    for path in tables.MEASURED.glob("*.txt"):
        (measured / path.name).write_text(path.read_text())
    run = measured / f"run_{tables.AFTER}_1.txt"
    run.write_text(run.read_text().replace("| **whole process** | **", "| **whole process** | **9"))
    monkeypatch.setattr(tables, "MEASURED", measured)
    assert tables.tables() != (DOCS / "performance" / "predictor_tables.md").read_text()


def test_the_install_page_lists_every_extra_of_the_project() -> None:
    """The extras table of the Install page names exactly the packages of pyproject.toml."""
    import re

    tomllib = pytest.importorskip("tomllib", reason="tomllib (Python 3.11+)")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = {
        extra: {re.split(r"[<>=\[ ]", item, maxsplit=1)[0] for item in items}
        for extra, items in project["optional-dependencies"].items()
    }
    rows = re.findall(r"^\| `(\w+)` \| ([^|]+) \|", (DOCS / "install.md").read_text(), re.M)
    listed = {extra: {name.strip() for name in names.split(",")} for extra, names in rows}
    assert listed == wanted


def test_the_protocols_quoted_on_the_study_pages_are_the_code() -> None:
    """The budgets the study and results pages describe in words are the ones the runs use."""
    from examples.sail.studies.eth_ucy_runs import Budget
    from examples.sail.studies.synthetic import SyntheticBudget

    half, converged = Budget(), Budget.converged()
    study = (DOCS / "results" / "study.md").read_text()
    results = (DOCS / "results" / "eth_ucy.md").read_text()
    assert (half.epochs, half.samples_per_epoch, half.val_samples) == (8, 2048, 2000)
    assert "8 epochs of 2,048 random windows" in study and "2,000 validation windows" in study
    assert "**8 epochs of 2,048 randomly drawn windows**" in results
    assert (converged.min_epochs, converged.patience, converged.epochs) == (5, 3, 24)
    assert (
        "at least 5, and on until the validation minFDE has not improved for\n3 epochs, at most 24"
        in study
    )
    assert converged.samples_per_epoch is None and "one whole pass" in study
    assert (converged.warmup_epochs, converged.recluster_every) == (2, 1)  # 24·10/120, 24·5/120
    world = SyntheticBudget.converged()
    assert (world.epochs, world.warmup_epochs, world.recluster_every) == (96, 8, 4)
    assert world.min_epochs == converged.min_epochs and world.patience == world.epochs
    words = " ".join(study.split())
    assert "every one of 96 passes (warm-up 8, re-clustering every 4)" in words
    script = (ROOT / "scripts" / "study.sh").read_text()
    assert "--variants A B C D E --seeds 0 1 2\n" in script and "3 seeds each" in study
    # the every-pass check (every_pass.py): the rule the page fixes in words, with the
    # patience of the superseded runs
    import torch

    from examples.sail.studies.every_pass import MARGIN

    superseded = torch.load(
        ROOT / "results" / "synthetic_converged_patience6" / "F-s1.pt", weights_only=False
    )["budget"]
    from examples.sail.studies.study import shared_cap

    earlier_cap = shared_cap(ROOT / "results" / "synthetic_converged_cap48")
    assert superseded["patience"] == 6 and superseded["epochs"] == earlier_cap == 48
    assert f"those of the cap of {earlier_cap} " in words and "Cap 48 budget" in words
    assert (
        f"a validation minFDE at least {100 * MARGIN:.0f} % below the one that patience keeps, "
        f"a patience of {superseded['patience']} stops the world's runs too early" in words
    )


def test_the_study_pages_variant_table_is_the_code() -> None:
    """The study page's table of variants has a row for every compared variant, in the
    study's order, and each option's row names the setting it changes."""
    import re

    from examples.sail.studies.study import VARIANTS
    from examples.sail.studies.variants import OPTIONS, SETTINGS

    study = (DOCS / "results" / "study.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| (.+) \|$", study, re.M))
    assert tuple(rows) == VARIANTS
    for option in OPTIONS:
        ((field, value),) = SETTINGS[option].items()
        shown = json.dumps(value) if isinstance(value, str) else value
        assert f"`{field}={shown}`" in rows[option], option


def test_the_readme_quotes_the_study_headline() -> None:
    """Every change with its interval in the README's tail paragraph is a cell of the
    generated headline (the README cannot drift from the committed study)."""
    import re

    readme = (ROOT / "README.md").read_text()
    paragraph = readme[readme.index("**What SAIL buys on the tail") :].split("\n\n")[0]
    quoted = re.findall(r"[-+]\d+\.\d % \[[-+]\d+\.\d, [-+]\d+\.\d\]", paragraph)
    headline = (DOCS / "results" / "study_headline.md").read_text()
    assert len(quoted) >= 6
    assert [q for q in quoted if q not in headline] == []


def test_the_counts_quoted_on_the_results_pages_are_the_committed_runs() -> None:
    """Window counts and step counts in the pages' prose, against the committed results and
    the code that made them."""
    import torch

    from examples.sail.studies.eth_ucy_runs import Budget
    from examples.sail.studies.synthetic import SyntheticBudget
    from examples.sail.training.config import TrainConfig
    from longtail_contrast.attributes import tail_subsets

    results, study = (DOCS / "results" / n for n in ("eth_ucy.md", "study.md"))
    results, study = results.read_text(), study.read_text()
    sizes = {}
    for scene in ("eth", "hotel"):
        test = torch.load(RESULTS / "eth_ucy_modes" / scene / "baselines.pt", weights_only=False)
        fde = test["cv1"][1]
        sizes[scene] = (len(fde), int(tail_subsets(fde, (1,))["Top 1%"].sum()))
    assert sizes == {"eth": (364, 4), "hotel": (1197, 12)}
    assert (
        "ETH's test split has 364 windows, so its Top 1 % is 4 windows, and\n  HOTEL's is 12"
        in results
    )
    half = Budget()
    steps = half.epochs * half.samples_per_epoch // TrainConfig.batch_size
    assert steps == 512 and results.count("512 steps") == 3
    assert 3 * steps == 1536 and "24 epochs (1,536 steps per run)" in results
    world = SyntheticBudget()
    assert (world.scene_seconds, world.epochs, world.samples_per_epoch) == (160.0, 8, 4096)
    assert (world.warmup_epochs, world.recluster_every) == (2, 1)
    assert (
        "160 s scenes" in study
        and "8\n  epochs of 4,096 samples, warm-up 2, re-clustering every epoch" in study
    )
    labels = torch.load(RESULTS / "synthetic" / "baselines.pt", weights_only=False)["labels"]
    assert len(labels) == 10947 and "(10,947 samples)" in study


def _demo_figures() -> object:
    return _script(DOCS / "scripts" / "demo_figures.py")


def test_the_demo_figures_are_the_committed_demo_run() -> None:
    """The Report and Model pages' figures of the demo are written from its committed tables,
    and the plots on those pages are the ones that run drew."""
    figures = _demo_figures()
    assert (DOCS / "results" / "demo_figures.md").read_text() == figures.figures_markdown()
    source = json.loads((RESULTS / "demo" / "source.json").read_text())
    assert sorted(source["plots"]) == sorted(figures.PLOTS)
    for name, expected in source["plots"].items():
        assert figures.digest(DOCS / "images" / "sail" / name) == expected, name
    for page, snippet in (("report", "report"), ("model", "scorer")):
        text = (DOCS / "examples" / f"{page}.md").read_text()
        assert f'--8<-- "docs/results/demo_figures.md:{snippet}"' in text, page


def test_a_changed_demo_table_changes_the_figures(tmp_path: Path) -> None:
    """The snippets follow the tables: another minFDE_1 gives another text."""
    import shutil

    figures = _demo_figures()
    copy = tmp_path / "demo"
    shutil.copytree(RESULTS / "demo", copy)
    overall = copy / "demo" / "overall.csv"
    overall.write_text(overall.read_text().replace("SAIL,minFDE_1,1,", "SAIL,minFDE_1,1,1"))
    assert figures.figures_markdown(copy) != figures.figures_markdown()


def test_the_study_pages_budget_comparison_quotes_study_csv() -> None:
    """The converged section's minFDE of `0` and `F` at both budgets (Top 1 % by `cv`, and
    All) are the cells of the committed study.csv, to the millimetre."""
    import csv

    with (DOCS / "results" / "study.csv").open() as file:
        rows = list(csv.DictReader(file))

    def metres(budget: str, variant: str, subset: str) -> str:
        (row,) = [r for r in rows if (r["dataset"], r["budget"], r["variant"], r["ranking"],
                  r["subset"]) == ("eth_ucy", budget, variant, "cv", subset)]  # fmt: skip
        return f"{float(row['minFDE']):.3f} m"

    page = " ".join((DOCS / "results" / "study.md").read_text().split())
    plain_all = f"from {metres('half_pass', '0', 'All')} to {metres('converged', '0', 'All')}"
    plain_tail = (
        f"from {metres('half_pass', '0', 'Top 1%')} to {metres('converged', '0', 'Top 1%')}"
    )
    full_tail = f"({metres('half_pass', 'F', 'Top 1%')}, then {metres('converged', 'F', 'Top 1%')})"
    for quoted in (plain_all, plain_tail, full_tail):
        assert quoted in page, quoted
