"""Put the three attribute targets of $L_{attr}$ on one scale."""

from __future__ import annotations

import torch
from torch import Tensor

from .._state import LoadsWhole
from ..checks import check_choice, check_count, check_features, check_valid

__all__ = ["AttributeNormalizer"]

METHODS = ("log1p_standard", "quantile")
_QUANTILE_LEVELS = 101


class AttributeNormalizer(LoadsWhole):
    r"""A per-attribute monotone transform fitted on training attributes.

    The attributes live on very different scales (metres, s$^{-1}$, m/s³ + rad/s) and
    are heavy-tailed; the MSE of $L_{attr}$ needs them comparable.

    * ``"log1p_standard"``: $z = (\log(1 + \max(x, 0)) - \mu) / \sigma$ per attribute,
      with $\mu, \sigma$ over the fitted values ($\sigma$ floored at 1e-6).
    * ``"quantile"``: $z = \hat F(x) \in [0, 1]$, the empirical CDF by linear
      interpolation between 101 stored quantiles.

    Parameters
    ----------
    num_attributes : int
        ``A``, columns of the attribute matrix (3: $y_e, y_r, y_s$).
    method : {"log1p_standard", "quantile"}
        The transform.

    Notes
    -----
    Everything fitted is a persistent buffer, so the normaliser travels in the
    model's ``state_dict``.
    """

    mean: Tensor
    std: Tensor
    quantiles: Tensor
    fitted: Tensor

    def __init__(self, num_attributes: int = 3, *, method: str = "log1p_standard") -> None:
        super().__init__()
        self.num_attributes = check_count("num_attributes", num_attributes)
        self.method = check_choice("method", method, METHODS)
        self.register_buffer("mean", torch.zeros(self.num_attributes, dtype=torch.float64))
        self.register_buffer("std", torch.ones(self.num_attributes, dtype=torch.float64))
        self.register_buffer(
            "quantiles", torch.zeros(_QUANTILE_LEVELS, self.num_attributes, dtype=torch.float64)
        )
        self.register_buffer("fitted", torch.tensor(False))

    def fit(self, values: Tensor, valid: Tensor | None = None) -> AttributeNormalizer:
        """Fit on ``values`` ``(N, A)``; ``valid`` is ``(N,)`` or ``(N, A)`` bool. Returns self.

        Raises before any statistic changes when an attribute has no valid value.
        """
        self._check(values, "values")
        valid = self._valid(values, valid)
        empty = [a for a in range(self.num_attributes) if not bool(valid[:, a].any())]
        if empty:
            raise ValueError(f"attributes {empty} have no valid value to fit")
        x = values.detach().to(torch.float64)
        levels = torch.linspace(0, 1, _QUANTILE_LEVELS, dtype=torch.float64, device=x.device)
        columns = [x[valid[:, a], a] for a in range(self.num_attributes)]
        logged = [torch.log1p(column.clamp(min=0)) for column in columns]
        mean = torch.stack([column.mean() for column in logged])
        std = torch.stack([column.std(unbiased=False) for column in logged]).clamp(min=1e-6)
        quantiles = torch.stack([torch.quantile(column, levels) for column in columns], dim=1)
        self.mean.copy_(mean)
        self.std.copy_(std)
        self.quantiles.copy_(quantiles)
        self.fitted.fill_(True)
        return self

    def transform(self, values: Tensor) -> Tensor:
        """Normalised ``(N, A)`` (same dtype as ``values``, float32 for lower precision)."""
        self._check(values, "values")
        self._require_fit()
        x = values.to(torch.float64)
        if self.method == "log1p_standard":
            z = (torch.log1p(x.clamp(min=0)) - self.mean) / self.std
        else:
            levels = torch.linspace(0, 1, _QUANTILE_LEVELS, dtype=torch.float64, device=x.device)
            z = torch.stack(
                [_interpolate(x[:, a], self.quantiles[:, a], levels) for a in range(x.shape[1])],
                dim=1,
            )
        return z.to(values.dtype if values.dtype == torch.float64 else torch.float32)

    def inverse_transform(self, normalized: Tensor) -> Tensor:
        """Back to the attribute scale (``"quantile"``: within the fitted range).

        Raises a ValueError, rather than returning inf, for a normalised value whose
        attribute exceeds the output dtype's range (``"log1p_standard"`` inverts through
        an exponential, so a z of a few hundred already does).
        """
        self._check(normalized, "normalized")
        self._require_fit()
        z = normalized.to(torch.float64)
        if self.method == "log1p_standard":
            x = torch.expm1(z * self.std + self.mean)
        else:
            levels = torch.linspace(0, 1, _QUANTILE_LEVELS, dtype=torch.float64, device=z.device)
            x = torch.stack(
                [_interpolate(z[:, a], levels, self.quantiles[:, a]) for a in range(z.shape[1])],
                dim=1,
            )
        x = x.to(normalized.dtype if normalized.dtype == torch.float64 else torch.float32)
        if not bool(torch.isfinite(x).all()):
            raise ValueError(
                f"normalized values up to {float(normalized.abs().max()):.4g} invert to attributes "
                f"beyond the {x.dtype} range"
            )
        return x

    def _check(self, values: Tensor, name: str) -> None:
        check_features(name, values, f"(N, {self.num_attributes})", 2, width=self.num_attributes)

    def _valid(self, values: Tensor, valid: Tensor | None) -> Tensor:
        if isinstance(valid, Tensor) and valid.dim() == 1:
            valid = check_valid("valid", valid, (values.shape[0],), values.device)
            return valid.unsqueeze(1).expand_as(values)
        return check_valid("valid", valid, tuple(values.shape), values.device)

    def _require_fit(self) -> None:
        if not bool(self.fitted):
            raise RuntimeError("AttributeNormalizer.fit must be called before transform")

    def extra_repr(self) -> str:
        return f"num_attributes={self.num_attributes}, method={self.method!r}"


def _interpolate(x: Tensor, xp: Tensor, fp: Tensor) -> Tensor:
    """``numpy.interp``: piecewise-linear through ``(xp, fp)``, ``xp`` non-decreasing, clamped."""
    position = torch.searchsorted(xp.contiguous(), x.contiguous(), right=True).clamp(1, len(xp) - 1)
    left, right = xp[position - 1], xp[position]
    span = right - left
    weight = torch.where(span > 0, (x - left) / torch.where(span > 0, span, 1.0), 1.0).clamp(0, 1)
    return fp[position - 1] + weight * (fp[position] - fp[position - 1])
