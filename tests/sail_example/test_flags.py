"""Flags generated from configuration dataclasses: types, defaults, bool pairs, minimums and
choices, and the round trip of a source configuration through a checkpoint's plain values."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import pytest

from examples.sail.data.sources import SourceConfig
from examples.sail.flags import add_fields, field_values, option


@dataclass(frozen=True)
class Example:
    count: int = option(3, "a count", minimum=1)
    rate: float = option(0.5, "a rate")
    mode: str = option("a", "a mode", choices=("a", "b"))
    where: Path | None = option(None, "a folder")
    on: bool = option(True, "a switch", flag="--switch")
    hidden: int = 7  # no help: no flag


def parse(*argv: str) -> Example:
    parser = argparse.ArgumentParser()
    add_fields(parser, Example)
    return Example(**field_values(Example, parser.parse_args(list(argv))))


def test_the_defaults_are_the_fields_and_the_flags_set_them() -> None:
    assert parse() == Example()
    got = parse("--count", "5", "--rate", "0.25", "--mode", "b", "--where", "x", "--no-switch")
    assert got == Example(count=5, rate=0.25, mode="b", where=Path("x"), on=False)


@pytest.mark.parametrize("argv", [["--count", "0"], ["--count", "1.5"], ["--mode", "c"],
                                  ["--hidden", "1"]])  # fmt: skip
def test_bad_values_and_fields_without_help_are_refused(argv: list[str]) -> None:
    with pytest.raises(SystemExit):
        parse(*argv)


def test_a_field_of_a_type_without_a_flag_is_a_type_error() -> None:
    @dataclass
    class Pairs:
        pair: tuple[int, int] = option((1, 2), "a pair")

    with pytest.raises(TypeError, match=r"Pairs.pair: no flag for tuple\[int, int\]"):
        add_fields(argparse.ArgumentParser(), Pairs)


def test_a_source_round_trips_through_plain_values() -> None:
    source = SourceConfig(source="eth_ucy", root=Path("data/eth_ucy"), scene="hotel")
    plain = source.to_dict()
    assert plain["root"] == "data/eth_ucy" and plain["dataroot"] is None
    assert SourceConfig.from_dict(plain) == source
