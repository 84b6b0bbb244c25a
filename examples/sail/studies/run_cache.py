"""The studies' run cache: one small result file per finished run, written atomically."""

from __future__ import annotations

import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "UNFINISHED",
    "discard_progress",
    "is_cached",
    "last_epoch_kept",
    "progress_path",
    "run_file",
    "run_of",
    "save_result",
    "shared_budget",
    "store_run",
]

# the folder, beside a study's results, of the progress files of runs cut off part-way
# (`stopping.train_keeping_best`): hidden, so that no glob of results reads them
UNFINISHED = ".unfinished"
# the budget's fields that only say when a run stops, not how it trains
STOPPING_RULE = {"min_epochs", "patience"}


def run_file(variant: str, seed: int) -> str:
    """The name of one run's result file in a study's cache: ``VARIANT-sSEED.pt``."""
    return f"{variant}-s{seed}.pt"


def run_of(path: Path) -> tuple[str, int]:
    """The variant and seed of a result file named by `run_file`."""
    variant, seed = path.stem.rsplit("-s", 1)
    return variant, int(seed)


def progress_path(folder: Path, variant: str, seed: int) -> Path:
    """Where the run of ``variant`` and ``seed`` cached in ``folder`` keeps its progress until
    it finishes."""
    return folder / UNFINISHED / run_file(variant, seed)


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


def store_run(result: dict[str, object], folder: Path, variant: str, seed: int) -> None:
    """Cache a finished run's ``result`` in ``folder`` (`save_result`) and only then delete its
    progress file, so that a run cut off between the two resumes or is read, never lost."""
    save_result(result, folder / run_file(variant, seed))
    discard_progress(progress_path(folder, variant, seed))


def is_cached(path: Path, budget: Any) -> bool:
    """Whether ``path`` holds a finished run of this budget (a dataclass; a run of another
    budget is trained again). A field the budget gained after the run was cached counts at
    its default. A run of another stopping rule (``min_epochs``, ``patience``) counts when
    its validation curve shows that this budget's rule ends it alike
    (`stopping.ends_alike`): a run that trained to the cap is every longer patience's run."""
    if not path.exists():
        return False
    result = torch.load(path, weights_only=False)
    defaults = {field.name: field.default for field in fields(budget)}
    saved, wanted = {**defaults, **result["budget"]}, asdict(budget)
    if saved == wanted:
        return True
    # a field the run has and the budget lost differs too: such a run is trained again
    differing = {name for name in saved | wanted if saved.get(name) != wanted.get(name)}
    if not differing <= STOPPING_RULE:
        return False
    from .stopping import ends_alike  # it saves through this module

    rule = {name: wanted[name] for name in STOPPING_RULE}
    return ends_alike(result, epochs=wanted["epochs"], **rule)


def shared_budget(folder: Path, names: tuple[str, ...], *, concept: str) -> tuple[Any, ...]:
    """The values of the budget's fields ``names`` that every run cached in ``folder``
    shares; ``concept`` names them in the error raised when the runs differ or none is
    cached."""
    found = {
        tuple(budget[name] for name in names)
        for path in sorted(folder.glob("*-s*.pt"))
        for budget in [torch.load(path, weights_only=False)["budget"]]
    }
    if len(found) != 1:
        shown = sorted(values[0] for values in found) if len(names) == 1 else sorted(found)
        raise ValueError(f"the runs in {folder} need one {concept}, found {shown}")
    return found.pop()


def last_epoch_kept(result: dict[str, Any]) -> bool:
    """Whether a run kept the last epoch it trained (still improving when it stopped)."""
    trained = result.get("trained_epochs", result["budget"]["epochs"])
    return int(result["epoch"]) == int(trained)
