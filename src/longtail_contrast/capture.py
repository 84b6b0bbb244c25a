"""A forward hook that keeps a module's last output and survives copies and pickling."""

from __future__ import annotations

from typing import Any

from torch import nn

__all__ = ["OutputCapture"]


class OutputCapture:
    """Keeps the last output of ``module`` (e.g. HiVT's local encoder) for the objective.

    A lambda hook that sets an attribute on the model breaks the model: ``copy.deepcopy``
    fails on the held non-leaf tensor, ``torch.save(model)`` cannot pickle the lambda, and a
    deep copy's hook writes into the original. An `OutputCapture` is registered as the
    module's forward hook and holds the output itself; a deep copy or an unpickled copy of
    the module gets a fresh, empty capture that records the copy's own outputs, and the held
    output is never copied or pickled (``output`` is ``None`` in a copy until its next
    forward pass).

    Parameters
    ----------
    module : nn.Module
        The module whose output to keep.

    Examples
    --------
    >>> import torch
    >>> encoder = nn.Linear(4, 8)
    >>> capture = OutputCapture(encoder)
    >>> out = encoder(torch.randn(2, 4))
    >>> capture.output is out
    True
    """

    def __init__(self, module: nn.Module) -> None:
        if not isinstance(module, nn.Module):
            raise TypeError(f"module must be an nn.Module, got {type(module).__name__}")
        self.output: Any = None
        module.register_forward_hook(self)

    def __call__(self, module: nn.Module, args: Any, output: Any) -> None:
        self.output = output

    def __deepcopy__(self, memo: dict[int, Any]) -> OutputCapture:
        fresh = OutputCapture.__new__(OutputCapture)
        fresh.output = None
        return fresh

    def __getstate__(self) -> dict[str, Any]:
        return {"output": None}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.output = None

    def __repr__(self) -> str:
        held = "empty" if self.output is None else type(self.output).__name__
        return f"OutputCapture({held})"
