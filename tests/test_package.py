"""The package's version has one home, pyproject.toml."""

from __future__ import annotations

import re
from pathlib import Path

import longtail_contrast


def test_the_version_is_pyprojects() -> None:
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    declared = re.search(r'^version = "([^"]+)"', text, re.M).group(1)
    assert longtail_contrast.__version__ == declared


def _public_modules() -> list[str]:
    import pkgutil

    names = ["longtail_contrast"]
    for found in pkgutil.walk_packages(longtail_contrast.__path__, "longtail_contrast."):
        if not any(part.startswith("_") for part in found.name.split(".")):
            names.append(found.name)
    return names


def test_the_api_page_documents_exactly_the_exported_names() -> None:
    """Every object the API page renders is in its module's ``__all__``; every name of a
    public module's ``__all__`` is on the page (itself, under the top-level package, or by its
    whole module)."""
    import importlib
    import inspect

    page = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text()
    entries = [e for e in re.findall(r"^::: ([\w.]+)$", page, re.M) if _importable(e)]
    whole_modules = {e for e in entries if inspect.ismodule(_resolve(e))}
    for entry in set(entries) - whole_modules:
        module, name = entry.rsplit(".", 1)
        assert name in getattr(importlib.import_module(module), "__all__", ()), entry
    rendered = {e.rsplit(".", 1)[1] for e in entries if e not in whole_modules}
    for module_name in _public_modules():
        if module_name in whole_modules or module_name.endswith("lightning"):
            continue  # a whole module renders its own __all__; the callbacks are on the page
        module = importlib.import_module(module_name)
        for name in getattr(module, "__all__", ()):
            if inspect.ismodule(getattr(module, name)) or name.startswith("__"):
                continue
            assert name in rendered, f"{module_name}.{name} is exported but not on the API page"


def _importable(path: str) -> bool:
    """Whether the entry's module imports here: the Lightning callbacks need the optional
    ``lightning`` extra, which the numpy 2 environment leaves out."""
    try:
        _resolve(path)
    except ImportError as error:
        missing = error if isinstance(error, ModuleNotFoundError) else error.__cause__
        if not isinstance(missing, ModuleNotFoundError) or (missing.name or "").startswith(
            "longtail_contrast"
        ):
            raise
        return False
    return True


def _resolve(path: str) -> object:
    import importlib

    try:
        return importlib.import_module(path)
    except ImportError:
        module, name = path.rsplit(".", 1)
        return getattr(importlib.import_module(module), name)


def test_the_library_imports_no_optional_dependency_at_module_level() -> None:
    """scikit-learn, matplotlib and the Lightning packages are extras: no module of the
    library imports them when it is imported (the callbacks' modules import Lightning,
    which is what they are for)."""
    import ast

    optional = {"sklearn", "matplotlib", "pytorch_metric_learning", "shapely"}
    for path in (Path(__file__).resolve().parents[1] / "src" / "longtail_contrast").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in tree.body:  # module level only: a function may import lazily
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in optional, f"{path.name} imports {name}"
