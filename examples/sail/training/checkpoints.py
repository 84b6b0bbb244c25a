"""The SAIL trainer's checkpoint: everything needed to resume, written atomically."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from .trainer import Trainer

__all__ = ["CHECKPOINT", "load_checkpoint", "save_checkpoint"]

CHECKPOINT = "checkpoint.pt"


def save_checkpoint(trainer: Trainer, folder: Path) -> Path:
    """Write the checkpoint atomically: a temporary file, flushed to disk, then a rename."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CHECKPOINT
    temporary = folder / f".{CHECKPOINT}.tmp"
    with open(temporary, "wb") as file:
        torch.save(trainer.state_dict(), file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint written by `save_checkpoint`; a damaged file raises `RuntimeError`."""
    try:
        state = torch.load(path, weights_only=False)
    except Exception as error:  # torch raises several types for a truncated zip
        raise RuntimeError(f"{path} is not a readable checkpoint ({error})") from error
    missing = {"config", "epoch", "model", "optimizer"} - set(state)
    if missing:
        raise RuntimeError(f"{path} is not a SAIL checkpoint: it lacks {sorted(missing)}")
    return state
