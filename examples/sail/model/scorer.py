r"""The mode scorer of the SAIL predictor: the logit $\pi^k$ of each decoded mode.

The paper reads the mode probability from the decoder's state,
$(c^k_t, s^k_t), \pi^k = \phi_{MLP}(h_t, h_0)$. Measured on a toy whose right mode is visible
in the history (`tests/sail_example/model/test_sail_modes.py`), that head never learns the choice:
the GRU's last state barely varies across samples (its spread is about 1/20 of $h_0$'s), and
$h_0 = F_{fused}$ is dominated by the learned mode queries, the scene entering as a small
shift, so a shared MLP sees "which mode" but hardly "which scene". On the demo it ranked the
best mode first at chance level and put the highest probabilities on modes that are almost
never best.

`ModeScorer` scores each mode from what decides whether it is the right one: the mode's whole
track (the observed history followed by its decoded locations $c^k$), next to the target's
encoding $F_{target}$ and the mode's feature $F_{fused,k}$,

$$
\pi^k = \phi_\pi\big([F_{target};\ F_{fused,k};\ \psi(p_{1:T_h} \oplus c^k_{1:T_f})]\big),
$$

with $\psi$ and $\phi_\pi$ MLPs with LayerNorm (as HiVT's mode head). Every input is
detached: $L_{cls}$ trains the scorer only, so the classification can neither pull on the
trajectories and features that the other terms shape nor be pulled by them, and the scorer
can be fitted again on the final predictor (`train.TrainConfig.mode_refit_epochs`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

__all__ = ["ModeInputs", "ModeScorer"]


class ModeInputs(NamedTuple):
    """What `ModeScorer` reads; it detaches every part from the predictor.

    Attributes
    ----------
    target : Tensor
        ``(N, D)`` the target's encoding $F_{target}$.
    modes : Tensor
        ``(N, K, D)`` the mode features $F_{fused}$.
    history : Tensor
        ``(N, T_h, 2)`` observed positions, zero where invalid.
    loc : Tensor
        ``(N, K, T_f, 2)`` each mode's decoded locations $c^k$.
    """

    target: Tensor
    modes: Tensor
    history: Tensor
    loc: Tensor

    def select(self, indices: Tensor) -> ModeInputs:
        """The samples at ``indices``."""
        return ModeInputs(*(part[indices] for part in self))


def _normed_mlp(inp: int, hidden: int, out: int, layers: int) -> nn.Sequential:
    """``layers`` blocks of Linear → LayerNorm → ReLU, then a Linear to ``out``."""
    blocks: list[nn.Module] = []
    width = inp
    for _ in range(layers):
        blocks += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.ReLU()]
        width = hidden
    return nn.Sequential(*blocks, nn.Linear(width, out))


class ModeScorer(nn.Module):
    r"""$\pi^k = \phi_\pi([F_{target}; F_{fused,k}; \psi(\text{track}^k)])$ → ``(N, K)`` logits.

    Parameters
    ----------
    dim : int
        $D$, the width of the predictor's features.
    history_steps, future_steps : int
        $T_h$ and $T_f$: a mode's track has $T_h + T_f$ points.
    """

    def __init__(self, dim: int, history_steps: int, future_steps: int) -> None:
        super().__init__()
        self.track = _normed_mlp(2 * (history_steps + future_steps), dim, dim, layers=1)  # psi
        self.score = _normed_mlp(3 * dim, dim, 1, layers=2)  # phi_pi

    def forward(self, inputs: ModeInputs) -> Tensor:
        """``inputs`` → ``(N, K)`` mode logits."""
        target, modes, history, loc = (part.detach() for part in inputs)
        n, k = loc.shape[:2]
        past = history.unsqueeze(1).expand(n, k, *history.shape[1:])
        track = torch.cat([past, loc], dim=2).flatten(2)  # (N, K, 2 (T_h + T_f))
        features = torch.cat(
            [target.unsqueeze(1).expand(n, k, -1), modes, self.track(track)], dim=-1
        )
        return self.score(features).squeeze(-1)
