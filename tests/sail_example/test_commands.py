"""The example's one entry point, ``python -m examples.sail COMMAND``: the list of commands, each
command's ``--help``, the aliases of the old entry points, and the docs' copy of the list."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from examples.sail import __main__ as entry

ROOT = Path(__file__).resolve().parents[2]


def test_without_a_command_it_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    entry.main([])
    listed = capsys.readouterr().out
    assert listed == entry.usage() + "\n"
    for command in entry.COMMANDS:
        assert re.search(rf"^  {re.escape(command)} +\S", listed, re.MULTILINE), command


@pytest.mark.parametrize("command", list(entry.COMMANDS))
def test_each_command_has_its_help_under_its_own_name(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    program = sys.argv[0]
    with pytest.raises(SystemExit) as stop:
        entry.main([command, "--help"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: python -m examples.sail {command} ")
    assert sys.argv[0] == program  # the name is lent to argparse, then given back


def test_an_unknown_command_names_itself_and_the_list() -> None:
    with pytest.raises(SystemExit, match=r"unknown command 'trian'[\s\S]*commands:"):
        entry.main(["trian", "--epochs", "1"])


@pytest.mark.parametrize(
    ("alias", "command"),
    [("train", "train"), ("evaluate", "evaluate"), ("eth_ucy_benchmark", "benchmark")],
)
def test_the_old_entry_points_are_aliases_with_the_same_flags(alias: str, command: str) -> None:
    def help_of(*module: str) -> str:
        return subprocess.run(
            [sys.executable, "-m", *module, "--help"],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip

    assert help_of(f"examples.sail.{alias}") == help_of("examples.sail", command)


def test_the_docs_show_the_list_as_the_entry_point_prints_it() -> None:
    page = (ROOT / "docs" / "examples" / "index.md").read_text()
    assert f"```text\n{entry.usage()}\n```" in page


def test_the_docs_flag_table_lists_every_training_flag_with_its_default() -> None:
    """Each flag of ``train`` has a row in the Examples page's table, and a default written
    there as a value (in backticks) is the parser's, which the configuration's field gives."""
    from examples.sail.training.cli import build_parser

    page = (ROOT / "docs" / "examples" / "index.md").read_text()
    table = page[page.index("| Flag | Default | Meaning |") :].split("\n\n")[0]
    rows: dict[str, str] = {}
    for flags, default in re.findall(r"^\| (`--[^|]+) \| ([^|]+) \|", table, re.MULTILINE):
        for flag in re.findall(r"`(--[\w-]+)`", flags):
            rows[flag] = default.strip()
    for action in build_parser("train")._actions:
        flags = [flag for flag in action.option_strings if flag not in ("-h", "--help")]
        if not flags:
            continue
        listed = [flag for flag in flags if flag in rows]
        assert listed, f"{flags} has no row"
        written = re.fullmatch(r"`([^`]+)`", rows[listed[0]])
        if written and not listed[0].startswith("--no-"):
            value = written.group(1)
            if isinstance(action.default, int | float) and not isinstance(action.default, bool):
                assert float(value) == action.default, listed[0]
            else:
                assert value == str(action.default), listed[0]


def test_the_docs_layout_table_names_every_module_of_the_example() -> None:
    """Each module of ``examples/sail`` is named in the Examples page's layout table, by its
    path or, inside a folder's row, by its name (a module added later cannot go unlisted)."""
    page = (ROOT / "docs" / "examples" / "index.md").read_text()
    table = page[page.index("| Folder, module | Contents |") :].split("\n\n")[0]
    package = ROOT / "examples" / "sail"
    unlisted = []
    for path in sorted(package.rglob("*.py")):
        relative = path.relative_to(package)
        if path.name == "__init__.py":
            continue  # a package's marker, named by its folder
        folder_row = re.search(rf"`{re.escape(relative.parent.as_posix())}/` \(([^)]*)\)", table)
        named = f"`{relative.as_posix()}`" in table or (
            folder_row is not None and f"`{path.stem}`" in folder_row.group(1)
        )
        if not named:
            unlisted.append(relative.as_posix())
    assert unlisted == []
