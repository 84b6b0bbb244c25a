"""Command-line flags generated from a configuration dataclass, so that each default is written
once, in its field: ``--field-name`` (or the field's ``metadata["flag"]``), the type from the
annotation, the help from ``metadata["help"]``. A bool field gives ``--name`` and ``--no-name``;
``metadata["minimum"]`` makes an integer field refuse smaller values, ``metadata["choices"]``
lists a string field's values. Used by every layer, it imports none of them."""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["add_fields", "field_values", "option"]


def option(default: Any, help: str, **metadata: Any) -> Any:
    """A dataclass field with its command-line help (and ``flag``, ``minimum`` or ``choices``)."""
    return dataclasses.field(default=default, metadata={"help": help, **metadata})


def _count(minimum: int) -> Any:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    return parse


def _base_type(annotation: Any) -> Any:
    """``int`` for ``int | None``, the annotation itself otherwise."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        (kind,) = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
        return kind
    return annotation


def add_fields(
    group: argparse._ActionsContainer, config: type, only: Sequence[str] | None = None
) -> None:
    """One flag per field of the dataclass ``config`` that has help (of ``only``, if given)."""
    hints = typing.get_type_hints(config)
    for field in dataclasses.fields(config):
        if "help" not in field.metadata or (only is not None and field.name not in only):
            continue
        flag = field.metadata.get("flag", "--" + field.name.replace("_", "-"))
        kind = _base_type(hints[field.name])
        options: dict[str, Any] = {"dest": field.name, "default": field.default}
        if kind is bool:
            options["action"] = argparse.BooleanOptionalAction
        elif kind in (int, float, str, Path):
            minimum = field.metadata.get("minimum")
            options["type"] = _count(minimum) if minimum is not None else kind
            if "choices" in field.metadata:
                options["choices"] = field.metadata["choices"]
        else:
            raise TypeError(f"{config.__name__}.{field.name}: no flag for {hints[field.name]}")
        shown = "" if field.default is None else f" (default: {field.default})"
        group.add_argument(flag, help=field.metadata["help"] + shown, **options)


def field_values(config: type, args: argparse.Namespace) -> dict[str, Any]:
    """The parsed values of ``config``'s flags, by field name (the fields that have flags)."""
    names = {field.name for field in dataclasses.fields(config)}
    return {name: value for name, value in vars(args).items() if name in names}
