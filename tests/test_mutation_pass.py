"""The mutation pass stays applicable: each mutation's expression occurs once in today's code,
and the tests it runs exist (a refactor that moves an expression makes the pass fail loudly
here, not on its next run)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location(
    "mutation_pass", ROOT / "scripts" / "mutation_pass.py"
)
assert _SPEC is not None and _SPEC.loader is not None
mutation_pass = importlib.util.module_from_spec(_SPEC)
sys.modules["mutation_pass"] = mutation_pass  # its dataclass looks its module up there
_SPEC.loader.exec_module(mutation_pass)


@pytest.mark.parametrize("mutation", mutation_pass.MUTATIONS, ids=lambda m: m.name)
def test_each_mutation_applies_once_and_names_existing_tests(mutation) -> None:
    assert (mutation_pass.SRC / mutation.path).read_text().count(mutation.old) == 1
    assert mutation.old != mutation.new
    for test in mutation.tests:
        assert (ROOT / test.split("::")[0]).is_file(), test


def test_mutation_names_are_unique() -> None:
    names = [mutation.name for mutation in mutation_pass.MUTATIONS]
    assert len(names) == len(set(names))
