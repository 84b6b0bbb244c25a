"""HiVT adapters (no import of HiVT: its field conventions only): the augmenter's view of its
real input and its decoder behind the attribute heads' gated fusion."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from ..augment import AugmentedView
from ..checks import check_count
from ..heads import AttributeOutput
from ..objective import LongTailObjective

__all__ = ["FusedDecoder", "hivt_view"]


def hivt_view(data: Any, view: AugmentedView, *, historical_steps: int = 20) -> Any:
    r"""A copy of HiVT's ``TemporalData`` whose history is the augmented one, in every field
    HiVT's local encoder reads, each built as HiVT's ``process_argoverse`` builds it.

    With $p_t$ = ``view.traj`` and $m_t$ = ``~view.valid`` for $t < T_h$:

    * ``positions[:, :T_h]`` $= p_t$ (the scene frame, as HiVT's ``positions``);
    * ``padding_mask[:, :T_h]`` $= m_t$;
    * ``bos_mask[:, 0] = ~m_0``, ``bos_mask[:, t]`` $= m_{t-1} \wedge \neg m_t$;
    * ``x[:, 0] = 0``, ``x[:, t]`` $= p_t - p_{t-1}$, or 0 where $m_{t-1} \vee m_t$.

    The future steps, the lanes and the per-agent rotation are kept.

    Parameters
    ----------
    data : TemporalData
        HiVT's batch (``clone()``, item access), after ``forward`` set ``rotate_mat``.
    view : AugmentedView
        `AttributeGuidedAugmenter` applied to ``data["positions"][:, :T_h]`` with validity
        ``~data["padding_mask"][:, :T_h]``: ``traj (N, T_h, 2)``, ``valid (N, T_h)``.
    historical_steps : int
        $T_h$ (HiVT: 20).

    Returns
    -------
    TemporalData
        The copy, for ``local_encoder(data=view)`` and the momentum copy's ``key``.
    """
    h = check_count("historical_steps", historical_steps)
    n = data["positions"].shape[0]
    if view.traj.shape != (n, h, 2) or view.valid.shape != (n, h):
        raise ValueError(
            f"view must hold ({n}, {h}, 2) positions of the history, got {tuple(view.traj.shape)}"
        )
    copy = data.clone()
    padding = ~view.valid
    positions = copy["positions"].clone()
    positions[:, :h] = view.traj.to(positions.dtype)
    padding_mask = copy["padding_mask"].clone()
    padding_mask[:, :h] = padding
    bos_mask = torch.zeros_like(copy["bos_mask"])
    bos_mask[:, 0] = ~padding[:, 0]
    bos_mask[:, 1:h] = padding[:, : h - 1] & ~padding[:, 1:h]
    x = torch.zeros_like(copy["x"])
    step = positions[:, 1:h] - positions[:, : h - 1]
    x[:, 1:h] = step.masked_fill((padding[:, : h - 1] | padding[:, 1:h]).unsqueeze(-1), 0.0)
    copy["positions"], copy["padding_mask"], copy["bos_mask"], copy["x"] = (
        positions, padding_mask, bos_mask, x,
    )  # fmt: skip
    return copy


class FusedDecoder(nn.Module):
    r"""HiVT's decoder behind ADP's gated fusion: the mode features pass through the
    objective's attribute heads (`LongTailObjective.fuse`) before HiVT decodes them.

    HiVT's ``MLPDecoder(local_embed, global_embed)`` gets $F_{fused}$ instead of its
    ``global_embed`` ``(F, N, D)`` (the $F$ modes' features); HiVT's ``forward`` is unchanged.
    The heads' attribute predictions of the last call are ``attribute_heads``'s output (keep
    them with an `OutputCapture` on it, for the objective's ``attribute_values=``).

    Parameters
    ----------
    decoder : nn.Module
        HiVT's ``self.decoder``.
    objective : LongTailObjective
        The predictor's objective (a submodule of the predictor; referenced here, not
        registered twice).
    """

    fuse: Callable[..., AttributeOutput]

    def __init__(self, decoder: nn.Module, objective: LongTailObjective) -> None:
        super().__init__()
        if objective.attribute_heads is None:
            raise ValueError("gated fusion needs an objective with attribute heads")
        self.decoder = decoder
        self.__dict__["fuse"] = objective.fuse  # a bound method: copies follow the objective

    def forward(self, local_embed: Tensor, global_embed: Tensor) -> Any:
        """``local_embed (N, D)``, ``global_embed (F, N, D)`` → HiVT's decoder output."""
        fused = self.fuse(global_embed.transpose(0, 1)).fused.transpose(0, 1)
        return self.decoder(local_embed=local_embed, global_embed=fused)
