"""All-or-nothing checkpoint loading for the stateful components.

``nn.Module.load_state_dict`` copies every entry that fits and raises at the end for the rest,
so a checkpoint with one wrong-sized buffer leaves a queue or a memory bank half loaded. The
components check their own entries first and copy none of them unless all fit.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

from torch import Tensor, nn

__all__ = ["LoadsWhole", "refuse_mismatched"]


def refuse_mismatched(
    module: nn.Module,
    state_dict: Mapping[str, Any],
    prefix: str,
    strict: bool,
    missing_keys: list[str],
    error_msgs: list[str],
    resizable: Collection[str] = (),
) -> bool:
    """Whether ``module``'s own entries of ``state_dict`` must not be loaded: one has another
    shape than its tensor (any length for a 1-D name in ``resizable``), or, with ``strict``,
    one is missing. The reasons go to ``error_msgs`` / ``missing_keys``, which
    ``load_state_dict`` raises, as for its own checks."""
    problems: list[str] = []
    missing: list[str] = []
    own = {**module._parameters, **module._buffers}
    for name, tensor in own.items():
        if tensor is None or name in module._non_persistent_buffers_set:
            continue
        key = prefix + name
        if key not in state_dict:
            missing.append(key)
            continue
        incoming = state_dict[key]
        if not isinstance(incoming, Tensor):
            problems.append(f"{key} is a {type(incoming).__name__}, not a tensor")
        elif name in resizable:
            if incoming.dim() != tensor.dim():
                problems.append(
                    f"{key} must have {tensor.dim()} dimension(s), got {incoming.dim()}"
                )
        elif incoming.shape != tensor.shape:
            problems.append(
                f"size mismatch for {key}: copying a tensor of shape {tuple(incoming.shape)}, "
                f"the shape here is {tuple(tensor.shape)}"
            )
    if strict and missing:
        missing_keys.extend(missing)
    elif not problems:
        return False
    error_msgs.extend(problems)
    return True


class LoadsWhole(nn.Module):
    """An ``nn.Module`` whose own parameters and buffers load all together or not at all."""

    def _load_from_state_dict(
        self,
        state_dict: dict[str, Any],
        prefix: str,
        local_metadata: dict[str, Any],
        strict: bool,
        missing_keys: list[str],
        unexpected_keys: list[str],
        error_msgs: list[str],
    ) -> None:
        if refuse_mismatched(self, state_dict, prefix, strict, missing_keys, error_msgs):
            return
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
