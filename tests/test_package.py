"""The package's version has one home, pyproject.toml."""

from __future__ import annotations

import re
from pathlib import Path

import longtail_contrast


def test_the_version_is_pyprojects() -> None:
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    declared = re.search(r'^version = "([^"]+)"', text, re.M).group(1)
    assert longtail_contrast.__version__ == declared
