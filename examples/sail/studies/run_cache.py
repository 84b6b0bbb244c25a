"""The studies' run cache: one small result file per finished run, written atomically."""

from __future__ import annotations

import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import torch

__all__ = ["UNFINISHED", "discard_progress", "is_cached", "last_epoch_kept", "save_result"]

# the folder, beside a study's results, of the progress files of runs cut off part-way
# (`stopping.train_keeping_best`): hidden, so that no glob of results reads them
UNFINISHED = ".unfinished"


def save_result(result: dict[str, object], path: Path) -> None:
    """Write ``result`` to ``path`` through a temporary file and a rename, so an interrupted
    write never leaves a partial result."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    torch.save(result, temporary)
    os.replace(temporary, path)


def discard_progress(progress: Path) -> None:
    """Delete a finished run's progress file, and its folder once that is empty."""
    progress.unlink(missing_ok=True)
    if progress.parent.is_dir() and not any(progress.parent.iterdir()):
        progress.parent.rmdir()


def is_cached(path: Path, budget: Any) -> bool:
    """Whether ``path`` holds a finished run of this budget (a dataclass; a run of another
    budget is trained again). A field the budget gained after the run was cached counts at
    its default."""
    if not path.exists():
        return False
    saved = torch.load(path, weights_only=False)["budget"]
    defaults = {field.name: field.default for field in fields(budget)}
    return {**defaults, **saved} == asdict(budget)


def last_epoch_kept(result: dict[str, Any]) -> bool:
    """Whether a run kept the last epoch it trained (still improving when it stopped)."""
    trained = result.get("trained_epochs", result["budget"]["epochs"])
    return int(result["epoch"]) == int(trained)
