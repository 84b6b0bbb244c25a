"""Start SAIL from a checkpoint of the unmodified predictor (e.g. one of HiVT's published ones).

A predictor with the Integrations page's recipes inserted holds the original modules plus
SAIL's own (the objective with its momentum copy, the augmenter, the normaliser), and HiVT's
decoder sits one level down inside a `FusedDecoder`. `load_pretrained` maps the original
checkpoint onto it: every tensor of the checkpoint lands, none is skipped, the momentum copies
start from the loaded encoder, and only SAIL's modules keep their fresh initialisation.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from ..momentum import MomentumEncoder
from .hivt import FusedDecoder

__all__ = ["load_pretrained"]


def _is_added(module: nn.Module) -> bool:
    """A module this library added to the predictor: any of its ``nn.Module`` classes but a
    `FusedDecoder`, which wraps the predictor's own decoder."""
    return type(module).__module__.startswith("longtail_contrast.") and not isinstance(
        module, FusedDecoder
    )


def _original_names(model: nn.Module) -> tuple[dict[str, str], list[str]]:
    """(the predictor's own name → the model's name, the model's names in SAIL's modules).

    The original name of a tensor inside a `FusedDecoder` at ``path`` drops the wrapper's
    ``decoder.`` level (``decoder.decoder.w`` was HiVT's ``decoder.w``)."""
    added: list[str] = []
    fused: list[str] = []
    for path, module in model.named_modules():
        if _is_added(module) and not any(path.startswith(p + ".") for p in added if p):
            added.append(path)
        elif isinstance(module, FusedDecoder):
            fused.append(path)
    original: dict[str, str] = {}
    fresh: list[str] = []
    for name in model.state_dict():
        if any(p == "" or name.startswith(p + ".") for p in added):
            fresh.append(name)
            continue
        kept = name
        for path in sorted(fused, key=len, reverse=True):
            inner = f"{path}.decoder." if path else "decoder."
            if kept.startswith(inner):
                kept = (f"{path}." if path else "") + kept[len(inner) :]
                break
        original[kept] = name
    return original, fresh


def load_pretrained(model: nn.Module, state_dict: Mapping[str, Tensor]) -> list[str]:
    """Load a checkpoint of the unmodified predictor into the predictor with SAIL inserted.

    Every tensor of ``state_dict`` is copied to its place in ``model`` (a `FusedDecoder`'s
    wrapped decoder under the name it had before the wrapping); every momentum copy
    (`MomentumEncoder`) is then set equal to its online module, so AMCL's keys start from
    the loaded encoder; SAIL's own modules (the objective, the augmenter, the normaliser, any
    other module of this library) keep their state. Nothing is changed when the checkpoint
    does not fit: a tensor it lacks or holds beyond the predictor, or of another shape,
    raises before any is copied.

    Parameters
    ----------
    model : nn.Module
        The predictor with the recipes inserted, e.g. HiVT with `LongTailObjective` and
        `FusedDecoder`.
    state_dict : Mapping[str, Tensor]
        The unmodified predictor's ``state_dict()``; for a Lightning checkpoint, its
        ``"state_dict"`` entry.

    Returns
    -------
    list[str]
        The names in ``model.state_dict()`` that the checkpoint did not set: those of SAIL's
        modules, which start fresh.

    Examples
    --------
    >>> checkpoint = torch.load("HiVT-64.ckpt", map_location="cpu")  # doctest: +SKIP
    >>> fresh = load_pretrained(model, checkpoint["state_dict"])  # doctest: +SKIP
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be an nn.Module, got {type(model).__name__}")
    if not isinstance(state_dict, Mapping):
        raise TypeError(
            f"state_dict must be a mapping of names to tensors, got {type(state_dict).__name__}"
            " (for a Lightning checkpoint pass checkpoint['state_dict'])"
        )
    original, fresh = _original_names(model)
    missing = sorted(set(original) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(original))
    if missing or unexpected:
        raise ValueError(
            "the checkpoint does not fit the predictor: "
            f"{len(missing)} of its tensors missing ({', '.join(missing[:5]) or 'none'}), "
            f"{len(unexpected)} it does not have ({', '.join(unexpected[:5]) or 'none'})"
            "; nothing was loaded"
        )
    current = model.state_dict()
    for name, value in state_dict.items():
        if not isinstance(value, Tensor):
            raise TypeError(f"state_dict[{name!r}] must be a tensor, got {type(value).__name__}")
        if value.shape != current[original[name]].shape:
            raise ValueError(
                f"state_dict[{name!r}] has shape {tuple(value.shape)}, the predictor's "
                f"{tuple(current[original[name]].shape)}; nothing was loaded"
            )
    mapped = {original[name]: value for name, value in state_dict.items()}
    model.load_state_dict(mapped, strict=False)  # the names were checked above: all land
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, MomentumEncoder):
                module.target.load_state_dict(module.online.state_dict())
    return fresh
