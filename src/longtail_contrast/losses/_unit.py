"""Unit vectors over the whole floating range, for the cosine similarities of the losses."""

from __future__ import annotations

from torch import Tensor
from torch.nn import functional as F

from .._scaling import all_safe, power_of_two_scale

# Rows whose largest |entry| is in the safe range of `power_of_two_scale` are normalised as
# they are (by F.normalize itself when every row is, so values, gradients and the graph are
# those of F.normalize); rows outside it, where the squared norm of a float32 row under- or
# overflows or falls below F.normalize's eps of 1e-12, are first scaled by a power of two.


def unit_vectors(x: Tensor, dim: int) -> Tensor:
    r"""$x / \lVert x \rVert_2$ along ``dim``, for any finite ``x`` but 0 (which stays 0).

    ``F.normalize`` alone maps rows with $\lVert x \rVert < 10^{-12}$ to shorter vectors and
    overflows for float32 rows near $10^{19}$, so a loss on such embeddings silently changes
    (AMCL falls to $\log 2$). Rows outside $[2^{-32}, 2^{33})$ are scaled by a power of two
    first, which is exact and which the direction does not depend on; the scale is detached,
    and the gradient is the same because normalisation is scale-invariant.

    Parameters
    ----------
    x : Tensor
        Any shape, floating.
    dim : int
        The dimension normalised.

    Returns
    -------
    Tensor
        Like ``x``.
    """
    peak = x.detach().abs().amax(dim=dim, keepdim=True)
    if not all_safe(peak):
        scale = power_of_two_scale(peak)
        if not bool((scale == 1).all()):
            return F.normalize(x * scale.to(x.dtype), dim=dim)
    # no scaling node in the graph: the backward sums its gradients in the same order
    return F.normalize(x, dim=dim)
