"""The files the SAIL long-tail report writes (CSVs, markdown, plots) and its CLI.

The data and the oracle: `_report_cases`.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from _report_cases import PNG_MAGIC, run_a, run_b

from examples.sail.report import main, write_report
from longtail_contrast.metrics import format_table


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as file:
        return list(csv.DictReader(file))


def test_csvs_parse_back_to_the_tables(report: Path, tables: dict) -> None:
    folder = report.parent / "tables"
    names = {"overall", "mode_ranking", "by_error", "by_risk", "by_category", "worst_case"}
    names.add("error_curve")
    assert {path.stem for path in folder.glob("*.csv")} == names
    for path in folder.glob("*.csv"):
        assert "nan" not in path.read_text().lower()

    def check(row: dict[str, str], cell: dict) -> None:
        assert int(row["count"]) == cell["count"]
        if row["value"] == "":
            assert row["metric"] not in cell and int(row["count"]) == 0
        else:
            assert float(row["value"]) == cell[row["metric"]]

    overall = read_csv(folder / "overall.csv")
    assert len(overall) == 2 * 8
    for row in overall:
        assert float(row["value"]) == tables["overall"][row["model"]][row["metric"]]
    for row in read_csv(folder / "by_error.csv"):
        check(row, tables["by_error"][row["model"]][row["subset"]])
    for row in read_csv(folder / "worst_case.csv"):
        check(row, tables["worst_case"][row["model"]][row["subset"]])
    rows = read_csv(folder / "by_risk.csv")
    assert list(rows[0]) == [
        "horizon_s",
        "steps",
        "model",
        "subset",
        "metric",
        "k",
        "value",
        "count",
    ]
    assert len(rows) == 2 * 2 * 7 * 2  # horizons × models × subsets × metrics
    for row in rows:
        check(row, tables["by_risk"][f"{row['horizon_s']} s"][row["model"]][row["subset"]])
    rows = read_csv(folder / "by_category.csv")
    empty = [row for row in rows if row["value"] == ""]
    assert {(row["horizon_s"], row["category"]) for row in empty} == {("1", "High Curvature Turn")}
    for row in rows:
        check(row, tables["by_category"][f"{row['horizon_s']} s"][row["model"]][row["category"]])
    curve = read_csv(folder / "error_curve.csv")
    assert [int(row["top_percent"]) for row in curve[:100]] == list(range(1, 101))


def test_report_md_holds_the_tables_and_links(report: Path, tables: dict) -> None:
    text = report.read_text()
    assert text.startswith("# A vs B\n")
    assert "nan" not in text.lower()
    for section in ("Table 2", "Table 3", "Table 4", "Table 5", "Table 6", "Fig. 7"):
        assert f"({section})" in text
    assert format_table(tables["by_error"]) in text
    assert format_table(tables["worst_case"]) in text
    assert "| Horizon | Model | Top 1% |" in text
    turn = list(tables["by_category"]["1 s"]["A"]).index("High Curvature Turn")
    states = text.split("## By driving state")[1].splitlines()
    row = next(line for line in states if line.startswith("| 1 s | A |"))
    assert row.split(" | ")[2 + turn] == "-"
    overall = tables["overall"]["A"]
    assert f"| A | 99 | {overall['minADE_1']:.2f} | {overall['minADE_3']:.2f} |" in text
    assert "Samples per subset: Top 1% 1, Top 2% 2" in text
    for plot in ("error_vs_tail", "efc_stability", "risk_horizon_heatmap", "worst_cases"):
        assert f"(plots/{plot}.png)" in text


def test_plots_are_valid_pngs(report: Path) -> None:
    plots = sorted(path.name for path in (report.parent / "plots").iterdir())
    expected = ["efc_stability.png", "error_vs_tail.png", "risk_horizon_heatmap.png"]
    assert plots == [*expected, "worst_cases.png"]
    for name in plots:
        data = (report.parent / "plots" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_a_single_run_without_efc_skips_the_stability_plot(tmp_path: Path) -> None:
    path = write_report(tmp_path, [run_b()], "B alone")
    text = path.read_text()
    assert "No run has EFC stability records" in text
    assert "(plots/efc_stability.png)" not in text
    assert not (tmp_path / "plots" / "efc_stability.png").exists()
    assert (tmp_path / "plots" / "risk_horizon_heatmap.png").read_bytes().startswith(PNG_MAGIC)


def test_cli_compares_two_saved_runs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run_a().save(tmp_path / "sail" / "predictions.pt")
    run_b().save(tmp_path / "baseline.pt")
    out = tmp_path / "report"
    arguments = [str(tmp_path / "sail"), str(tmp_path / "baseline.pt"), "--out", str(out)]
    main([*arguments, "--title", "SAIL vs baseline"])
    text = (out / "report.md").read_text()
    assert text.startswith("# SAIL vs baseline") and "| B |" in text
    assert str(out / "report.md") in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing"), "--out", str(out)])
