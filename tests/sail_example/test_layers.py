"""The example is layered data → model → training → report → studies: a module imports only
from its own layer or an earlier one (the entry points at the top may import any), and the
library never imports the example."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "sail"
LAYERS = ("data", "model", "training", "report", "studies")


def imported_modules(path: Path, package: str) -> list[tuple[int, str]]:
    """``(line, dotted module)`` of every import in ``path``, relative imports resolved
    against ``package`` (the module's own package)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[: len(parts) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names = [f"{module}.{alias.name}" for alias in node.names]
            # ``from . import x`` names a module or an attribute: the package's layer either way
            found += [(node.lineno, module if node.module else name) for name in names]
    return found


def layer_of(module: str) -> str | None:
    parts = module.split(".")
    if parts[:2] != ["examples", "sail"] or len(parts) < 3 or parts[2] not in LAYERS:
        return None
    return parts[2]


def layer_violations(root: Path) -> list[str]:
    """``file:line: layer imports later.module`` for every import that runs back up."""
    found = []
    for path in sorted(root.rglob("*.py")):
        relative = path.relative_to(root.parents[1]).with_suffix("")
        parts = list(relative.parts)
        package = ".".join(parts if parts[-1] == "__init__" else parts[:-1])
        own = layer_of(".".join(parts))
        if own is None:
            continue  # the entry points and the package's own __init__
        for line, module in imported_modules(path, package.removesuffix(".__init__")):
            target = layer_of(module)
            if target is not None and LAYERS.index(target) > LAYERS.index(own):
                found.append(f"{path.relative_to(root.parents[1])}:{line}: {own} imports {module}")
    return found


def test_no_module_imports_a_later_layer() -> None:
    assert layer_violations(EXAMPLE) == []


def test_the_check_finds_an_import_that_runs_back_up(tmp_path: Path) -> None:
    fake = tmp_path / "examples" / "sail"
    for layer in ("data", "model", "report"):
        (fake / layer).mkdir(parents=True)
        (fake / layer / "__init__.py").write_text("")
    (fake / "data" / "samples.py").write_text(
        "from ..model.baselines import constant_velocity\nfrom . import scenes\n"
    )
    (fake / "model" / "errors.py").write_text("import examples.sail.report.tables\n")
    (fake / "report" / "cli.py").write_text("from ..model.errors import predict\n")
    assert layer_violations(fake) == [
        "examples/sail/data/samples.py:1: data imports examples.sail.model.baselines",
        "examples/sail/model/errors.py:1: model imports examples.sail.report.tables",
    ]


@pytest.mark.parametrize("path", sorted((ROOT / "src").rglob("*.py")), ids=lambda p: p.name)
def test_the_library_never_imports_the_example(path: Path) -> None:
    for _, module in imported_modules(path, "longtail_contrast"):
        assert not module.startswith("examples"), f"{path.name} imports {module}"
