"""The one home of input validation, and of the losses' reduction and connected zero.

Every public entry point validates its arguments here so that bad input fails
early with a message naming the argument, the expected shape and what arrived.

One exception type per kind of mistake:

- ``TypeError``: the argument is of the wrong kind: not a tensor or not a number, a float or
  a bool where an integer is needed, a floating tensor where an integer one is (or the
  reverse), a bool tensor where numbers are.
- ``ValueError``: the right kind with a wrong value: out of range, the wrong shape or device,
  NaN or inf, an unknown choice, a meta tensor (no values).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager

import torch
from torch import Tensor

REDUCTIONS = ("mean", "sum", "none")
SCALAR_REDUCTIONS = ("mean", "sum")  # where a per-item result has no meaning


def check_real(name: str, value: float | Tensor) -> float:
    """Return ``value`` as a float, raising a TypeError unless it is a real number (Python,
    NumPy or a one-element real tensor; not a bool or a string). NaN passes: ranges are the
    caller's."""
    if isinstance(value, Tensor):
        if value.numel() != 1 or value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be a real number, got {describe(value)}")
        check_not_meta(name, value)
        return float(value.item())
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r:.80}")
    return float(value)


def check_reals(name: str, values: Sequence[float], count: int) -> tuple[float, ...]:
    """``values`` as a tuple of ``count`` floats, raising unless it is a sequence of exactly
    that many real numbers (each as `check_real`)."""
    if isinstance(values, str | bytes) or not isinstance(values, Sequence):
        raise TypeError(f"{name} must be a sequence of {count} numbers, got {values!r:.80}")
    if len(values) != count:
        raise ValueError(f"{name} must be a sequence of {count} numbers, got {values!r:.80}")
    return tuple(check_real(f"{name}[{i}]", value) for i, value in enumerate(values))


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as a float, raising unless it is finite and > 0."""
    value = check_real(name, value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value}")
    return value


def check_count(name: str, value: int, minimum: int = 1) -> int:
    """Return ``value`` as an int: a TypeError unless it is an integer (Python or NumPy, not a
    bool), a ValueError unless it is ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer >= {minimum}, got {value!r:.80}")
    if int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_non_negative(name: str, value: float, unit: str = "") -> float:
    """Return ``value`` as a float, raising unless it is finite and >= 0."""
    value = check_real(name, value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0{unit}, got {value}")
    return value


def check_fraction(name: str, value: float) -> float:
    """Return ``value`` as a float, raising unless it lies in (0, 1]."""
    value = check_real(name, value)
    if not 0.0 < value <= 1.0:
        raise ValueError(f"{name} must lie in (0, 1], got {value}")
    return value


def check_dt(dt: float) -> float:
    """The time step in seconds, a finite number > 0."""
    dt = check_real("dt", dt)
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number of seconds > 0, got {dt}")
    return dt


def check_choice(name: str, value: str, choices: Sequence[str]) -> str:
    """Return ``value`` unchanged, raising unless it is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


@contextmanager
def argument_names(names: Mapping[str, str]) -> Iterator[None]:
    """Re-raise a component's ``ValueError``/``TypeError`` under the caller's argument names.

    A composite (e.g. `LongTailObjective`) builds components whose checks name *their*
    parameters; every message here starts with the parameter's name, so ``names`` maps it to
    the name the user passed (``{"seed": "efc_seed"}``).
    """
    try:
        yield
    except (ValueError, TypeError) as error:
        first, space, rest = str(error).partition(" ")
        if first not in names:
            raise
        raise type(error)(names[first] + space + rest) from error


def check_features(
    name: str, x: Tensor, shape: str, ndim: int, *, width: int | None = None
) -> None:
    """Raise unless ``x`` is a floating tensor of rank ``ndim`` (and a last dimension of
    ``width``, if given) with finite entries.

    ``shape`` is the human-readable expected shape, e.g. ``"(N, D)"`` or ``"(N, 32)"``.
    """
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape {shape}, got {type(x).__name__}")
    if x.dim() != ndim or (width is not None and x.shape[-1] != width):
        raise ValueError(f"{name} must be {shape}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating tensor, got {x.dtype}")
    check_not_meta(name, x)
    if not all_finite(x):
        raise ValueError(f"{name} contains NaN or inf")


def check_not_meta(name: str, x: Tensor) -> None:
    """Raise unless ``x`` holds values: the library computes on data (its checks, masks and
    clusterings read values), so a ``meta`` tensor gets this one error everywhere."""
    if x.is_meta:
        raise ValueError(
            f"{name} is a meta tensor (shape only, no values): longtail_contrast computes on "
            "data; materialise it first (e.g. module.to_empty(device=...) and initialise)"
        )


def all_finite(x: Tensor) -> bool:
    """Whether every entry of the floating tensor ``x`` is finite.

    One sum decides in the common case (NaN and inf propagate through it);
    only when the sum is not finite, which finite values can also cause by
    overflowing, is the exact element-wise test run. ``torch.isfinite`` alone
    costs several passes over the tensor.
    """
    total = x.sum(dtype=torch.float64 if x.dtype == torch.float64 else torch.float32)
    if bool(torch.isfinite(total)):
        return True
    return bool(torch.isfinite(x).all())


def check_result(name: str, result: Tensor) -> Tensor:
    """Return ``result``, raising where finite inputs gave inf or NaN: an overflow of the
    compute dtype (e.g. squared distances of coordinates near 1e19 in float32), which would
    otherwise pass silently into a loss or a table."""
    if not all_finite(result):
        raise ValueError(
            f"{name} overflows {result.dtype} on these inputs (finite, but too large or "
            "divided by too small a step): rescale them, or pass float64"
        )
    return result


def check_positions(name: str, x: Tensor, shape: str, ndim: int) -> None:
    """A finite floating tensor of rank ``ndim`` whose last dimension is 2 (x, y)."""
    check_features(name, x, shape, ndim, width=2)


def check_valid(
    name: str, valid: Tensor | None, shape: tuple[int, ...], device: torch.device
) -> Tensor:
    """A bool mask of ``shape`` (True = valid); ``None`` means everything is valid."""
    if valid is None:
        return torch.ones(shape, dtype=torch.bool, device=device)
    if not isinstance(valid, Tensor) or valid.dtype != torch.bool:
        got = valid.dtype if isinstance(valid, Tensor) else type(valid).__name__
        raise TypeError(f"{name} must be a bool tensor of shape {shape}, got {got}")
    if tuple(valid.shape) != tuple(shape):
        raise ValueError(f"{name} must be {tuple(shape)}, got {tuple(valid.shape)}")
    check_not_meta(name, valid)
    if valid.device != device:
        raise ValueError(f"{name} must be on {device} like the data, got {valid.device}")
    return valid


def check_labels(name: str, labels: Tensor, n: int | None) -> None:
    """Raise unless ``labels`` is a ``(n,)`` integer tensor (any length for ``n=None``)."""
    shape = "(N,)" if n is None else f"({n},)"
    if not isinstance(labels, Tensor) or labels.is_floating_point() or labels.is_complex():
        got = describe(labels)
        raise TypeError(f"{name} must be an integer tensor of shape {shape}, got {got}")
    if labels.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer tensor, got torch.bool")
    if labels.dim() != 1 or (n is not None and labels.shape[0] != n):
        raise ValueError(f"{name} must be {shape}, got {tuple(labels.shape)}")
    check_not_meta(name, labels)


def compute_dtype(x: Tensor) -> torch.dtype:
    """The dtype the losses compute in: float64 stays float64, everything else is float32."""
    return torch.float64 if x.dtype == torch.float64 else torch.float32


def reduce_loss(per_item: Tensor, valid: Tensor, reduction: str, anchor: Tensor) -> Tensor:
    """Apply ``reduction`` to per-item losses of which only ``valid`` ones count.

    ``per_item`` must already be zero where ``valid`` is False. With nothing
    valid, "mean" and "sum" return `connected_zero` of ``anchor``: a zero that stays
    connected to the graph, so DDP with ``find_unused_parameters=False`` works.
    """
    if reduction == "none":
        return per_item
    num_valid = int(valid.sum())
    if num_valid == 0:
        return connected_zero(anchor)
    total = per_item.sum()
    return total if reduction == "sum" else total / num_valid


def connected_zero(*tensors: Tensor) -> Tensor:
    """A scalar 0 that is graph-connected to every one of ``tensors``: a loss with nothing to
    average still reaches every parameter, so DDP with ``find_unused_parameters=False`` sees a
    gradient (of 0) for each.

    Each tensor enters through its first entry times 0 (the gradient of a slice is a zero
    tensor of the whole shape): ``t.sum() * 0`` would be NaN where the sum of finite
    entries overflows.
    """
    total = _first_times_zero(tensors[0])
    for tensor in tensors[1:]:
        total = total + _first_times_zero(tensor)
    return total


def _first_times_zero(tensor: Tensor) -> Tensor:
    return (tensor.reshape(-1)[:1] * 0).sum()


def describe(x: object) -> str:
    """``x``'s dtype and shape, or its type, for error messages."""
    if isinstance(x, Tensor):
        return f"{x.dtype} tensor of shape {tuple(x.shape)}"
    return type(x).__name__
