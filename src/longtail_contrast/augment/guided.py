r"""SAIL's dynamic strategy generator $\phi_{aug}$ (AGTA, §3.4.1), trained by REINFORCE."""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import distributed
from .._layers import mlp
from .._state import LoadsWhole
from ..checks import (
    check_choice,
    check_count,
    check_features,
    check_fraction,
    check_non_negative,
    check_positive,
    check_real,
    check_valid,
    connected_zero,
)
from . import functional
from .functional import FILLS, _check_inputs

__all__ = ["AttributeGuidedAugmenter", "AugmentedView", "Strategy"]

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class Strategy(IntEnum):
    """The four augmentation strategies, in the order of $\\phi_{aug}$'s outputs."""

    SIMPLIFY = 0
    SHIFT = 1
    MASK = 2
    SUBSET = 3


class AugmentedView(NamedTuple):
    r"""What `AttributeGuidedAugmenter` returns: one augmented view per agent.

    Attributes
    ----------
    traj : Tensor
        ``(N, T, 2)`` augmented positions (zeros where invalid).
    valid : Tensor
        ``(N, T)`` bool validity of the augmented view.
    strategy : Tensor
        ``(N,)`` int64 `Strategy` id applied to each agent.
    intensity : Tensor
        ``(N,)`` normalised intensity $i \in [0, 1]$ of the applied strategy (no gradient).
    log_prob : Tensor
        ``(N,)`` $\log \pi(a, i \mid y)$: log-probability of the strategy plus the log-density
        of the intensity; differentiable with respect to $\phi_{aug}$.
    entropy : Tensor
        ``(N,)`` entropy $H(\pi(\cdot \mid y))$ of the strategy distribution, differentiable;
        `AttributeGuidedAugmenter.policy_loss` uses it for the entropy bonus.
    """

    traj: Tensor
    valid: Tensor
    strategy: Tensor
    intensity: Tensor
    log_prob: Tensor
    entropy: Tensor


class AttributeGuidedAugmenter(LoadsWhole):
    r"""Pick one augmentation and its intensity per agent from its long-tail attributes.

    $\phi_{aug}$ is a small network (two MLPs, see ``hidden``) on the attribute vector
    $y = (y_e, y_r, y_s)$ (use the normalised attributes, e.g. the output of
    `AttributeNormalizer`, so the three inputs are on one scale):

    $$
    S = \phi_{aug}(y_e, y_r, y_s) = (\ell_1, \dots, \ell_4, \mu_1, \dots, \mu_4), \qquad
    \pi(a \mid y) = \operatorname{softmax}(\ell)_a, \qquad
    \bar\imath_a = \sigma(\mu_a) \in [0, 1],
    $$

    for $a \in$ (Simplify, Shift, Mask, Subset). In eval mode each agent gets the most
    probable strategy $a = \arg\max_a \pi(a \mid y)$ at intensity $\bar\imath_a$ (the
    paper's selection). In training mode the policy is sampled, so that it can learn:
    $a \sim \pi(\cdot \mid y)$ and the intensity is logit-normal,
    $i = \sigma(z)$, $z \sim \mathcal{N}(\mu_a, s^2)$ (median $\bar\imath_a$).
    The intensity sets the augmentation's parameter:

    | strategy | parameter | value |
    | --- | --- | --- |
    | Simplify | $\epsilon_{rdp}$ | ``i * max_simplify`` |
    | Shift | $\epsilon_{shift}$ | ``i * max_shift`` |
    | Mask | $\rho$ | ``1 - i * (1 - min_keep)`` |
    | Subset | $\gamma$ | ``1 - i * (1 - min_subset)`` |

    so $i = 0$ is the identity for every strategy and $i = 1$ the strongest allowed view.

    **Training** (REINFORCE, see `policy_loss`): the augmentation itself is not
    differentiable in its strategy or in the parameters of RDP, masking and subsetting, so
    $\phi_{aug}$ learns from a per-sample reward $R$ (e.g. the detached contrastive loss of
    the view: harder views are more informative) through the score-function estimator

    $$
    L_{policy} = -\frac{1}{N} \sum_n \big(R_n - b\big) \log \pi(a_n, i_n \mid y_n)
        - \lambda_H \frac{1}{N} \sum_n H\big(\pi(\cdot \mid y_n)\big),
    $$

    $\log \pi(a, i \mid y) = \log \pi(a \mid y) + \log p(i \mid a, y)$, with a running-mean
    baseline $b$ kept in a persistent buffer.

    Parameters
    ----------
    num_attributes : int
        Length of the attribute vector (3: $y_e, y_r, y_s$).
    hidden : int
        Width of the hidden layers. $\phi_{aug}$ (``augmenter.phi_aug``) is two MLPs of the
        same shape, $A \to$ ``hidden`` $\to$ ``hidden`` $\to 4$ with ReLU:
        ``phi_aug.strategy`` gives $\ell$ and ``phi_aug.intensity`` gives $\mu$. They share
        no layer, so the intensity's gradient noise cannot disturb the strategy features.
    max_simplify : float
        RDP tolerance at $i = 1$, metres. Default 0.5 m: several times the 0.1-0.2 m jitter of
        tracked positions, and small enough to keep the shape of a manoeuvre. A 3.5 m lane
        change over a 2 s history at 8 m/s stays within about 0.85 m of its chord, so 0.5 m
        keeps its two bends (4 of 20 points) where 1 m would reduce it to a straight line.
    max_shift : float
        $\epsilon_{\max}$, the bound of each offset coordinate at $i = 1$, metres.
        Default 1.0 m: the displacement is at most $\sqrt 2 \approx 1.41$ m, below half a
        lane width (1.75 m), so a shifted vehicle history stays in its lane.
    min_keep : float
        $\rho$ at $i = 1$, in $(0, 1]$. Default 0.5: on average half of the points survive;
        the current point is always kept.
    min_subset : float
        $\gamma$ at $i = 1$, in $(0, 1]$. Default 0.5: at least half of the history, i.e.
        3 of nuScenes' 5 past+current points, enough for a velocity and an acceleration.
    intensity_std : float
        $s > 0$, the standard deviation of the training-time intensity in logit space.
        Default 0.5 (at $\bar\imath = 0.5$ the sampled intensity has a standard deviation of
        about 0.12).
    baseline_momentum : float
        $m \in [0, 1)$ of the running-mean baseline $b \leftarrow m\,b + (1 - m)\,\bar R$.
    simplify_fill : {"drop", "interpolate"}
        How `simplify` treats dropped points (see `functional.simplify`).

    Notes
    -----
    For pedestrians (ETH/UCY, metres) scale the metric defaults down, e.g.
    ``max_simplify=0.2, max_shift=0.3``. The last layers of $\phi_{aug}$ start at zero:
    the initial policy is uniform over the four strategies (the paper's "random
    augmentation" ablation) at intensity 0.5.

    Examples
    --------
    >>> augmenter = AttributeGuidedAugmenter()
    >>> traj, valid = torch.randn(8, 5, 2).cumsum(1), torch.ones(8, 5, dtype=torch.bool)
    >>> view = augmenter(traj, valid, torch.randn(8, 3))
    >>> reward = torch.rand(8)  # e.g. the per-sample contrastive loss of the view, detached
    >>> augmenter.policy_loss(view, reward).backward()
    """

    baseline: Tensor
    baseline_steps: Tensor

    def __init__(
        self,
        num_attributes: int = 3,
        *,
        hidden: int = 32,
        max_simplify: float = 0.5,
        max_shift: float = 1.0,
        min_keep: float = 0.5,
        min_subset: float = 0.5,
        intensity_std: float = 0.5,
        baseline_momentum: float = 0.9,
        simplify_fill: str = "drop",
    ) -> None:
        super().__init__()
        self.num_attributes = check_count("num_attributes", num_attributes)
        self.hidden = check_count("hidden", hidden)
        self.max_simplify = check_non_negative("max_simplify", max_simplify, " metres")
        self.max_shift = check_non_negative("max_shift", max_shift, " metres")
        self.min_keep = check_fraction("min_keep", min_keep)
        self.min_subset = check_fraction("min_subset", min_subset)
        self.intensity_std = check_positive("intensity_std", intensity_std)
        self.baseline_momentum = check_real("baseline_momentum", baseline_momentum)
        if not 0.0 <= self.baseline_momentum < 1.0:
            raise ValueError(f"baseline_momentum must lie in [0, 1), got {baseline_momentum}")
        self.simplify_fill = check_choice("simplify_fill", simplify_fill, FILLS)
        self.phi_aug = _StrategyGenerator(self.num_attributes, self.hidden, len(Strategy))
        self.register_buffer("baseline", torch.zeros(()))
        self.register_buffer("baseline_steps", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------------ policy

    def policy(self, attributes: Tensor) -> tuple[Tensor, Tensor]:
        r"""The strategy probabilities $\pi(\cdot \mid y)$ and the intensities $\bar\imath$.

        Parameters
        ----------
        attributes : Tensor
            ``(N, A)`` (normalised) attribute vectors.

        Returns
        -------
        probabilities : Tensor
            ``(N, 4)``, rows sum to 1, columns in `Strategy` order.
        intensities : Tensor
            ``(N, 4)`` in $[0, 1]$: the eval-mode intensity of each strategy.
        """
        shape = f"(N, {self.num_attributes})"
        check_features("attributes", attributes, shape, 2, width=self.num_attributes)
        logits, location = self._outputs(attributes)
        return logits.softmax(dim=1), torch.sigmoid(location)

    def forward(
        self,
        traj: Tensor,
        valid: Tensor | None,
        attributes: Tensor,
        generator: torch.Generator | None = None,
    ) -> AugmentedView:
        """Augment every agent with its own strategy and intensity.

        Parameters
        ----------
        traj : Tensor
            ``(N, T, 2)`` floating positions (finite; zeros where invalid).
        valid : Tensor or None
            ``(N, T)`` bool, True = valid (``None``: all valid).
        attributes : Tensor
            ``(N, A)`` (normalised) attribute vectors, ``A = num_attributes``.
        generator : torch.Generator, optional
            Source of every random draw (the strategy and intensity samples in training mode,
            then the augmentations', strategy by strategy in `Strategy` order).

        Returns
        -------
        AugmentedView
            ``traj (N, T, 2)``, ``valid (N, T)``, ``strategy (N,)`` int64,
            ``intensity (N,)``, ``log_prob (N,)``, ``entropy (N,)``.
        """
        valid = _check_inputs(traj, valid)
        shape = f"(N, {self.num_attributes})"
        check_features("attributes", attributes, shape, 2, width=self.num_attributes)
        n = traj.shape[0]
        if attributes.shape[0] != n:
            raise ValueError(
                f"attributes must be ({n}, {self.num_attributes}) to match traj, "
                f"got {tuple(attributes.shape)}"
            )
        logits, location = self._outputs(attributes)
        log_probs = logits.log_softmax(dim=1)
        if self.training and n > 0:
            strategy = torch.multinomial(log_probs.detach().exp(), 1, generator=generator).squeeze(
                1
            )
            noise = torch.randn(n, generator=generator, device=logits.device, dtype=logits.dtype)
        else:
            strategy = log_probs.detach().argmax(dim=1)
            noise = logits.new_zeros(n)
        mu = location.gather(1, strategy.unsqueeze(1)).squeeze(1)
        z = mu.detach() + self.intensity_std * noise
        intensity = torch.sigmoid(z)
        # log-density of i = sigmoid(z), z ~ N(mu, s^2): log N(z) - log sigmoid'(z)
        log_density = (
            -0.5 * ((z - mu) / self.intensity_std) ** 2
            - math.log(self.intensity_std)
            - _LOG_SQRT_2PI
            + F.softplus(z)
            + F.softplus(-z)
        )
        log_prob = log_probs.gather(1, strategy.unsqueeze(1)).squeeze(1) + log_density
        entropy = -(log_probs.exp() * log_probs).sum(dim=1)
        out_traj, out_valid = self._augment(traj, valid, strategy, intensity, generator)
        return AugmentedView(out_traj, out_valid, strategy, intensity, log_prob, entropy)

    def policy_loss(
        self,
        view: AugmentedView,
        reward: Tensor,
        *,
        entropy_weight: float = 0.01,
        valid: Tensor | None = None,
    ) -> Tensor:
        r"""REINFORCE loss of $\phi_{aug}$ for one batch of views, with an entropy bonus.

        $$
        L_{policy} = -\frac{1}{N'} \sum_{n \in \text{valid}} (R_n - b)\,
            \log \pi(a_n, i_n \mid y_n)
            - \lambda_H \frac{1}{N'} \sum_{n \in \text{valid}} H\big(\pi(\cdot \mid y_n)\big)
        $$

        Its gradient is an unbiased estimate of $-\nabla \mathbb{E}[R] - \lambda_H \nabla H$
        (the baseline $b$ does not depend on $\phi_{aug}$, so it only lowers the variance).
        In training mode, after computing the loss, the baseline is updated with the batch's
        mean reward $\bar R$: $b \leftarrow m\,b + (1 - m)\,\bar R$ (the first batch sets
        $b = \bar R$ and is also its own baseline). Under ``torch.distributed``, $\bar R$ is
        the mean over the valid samples of all ranks, so every rank keeps the same baseline.

        Parameters
        ----------
        view : AugmentedView
            The output of `forward` (training mode, so that the choices were sampled).
        reward : Tensor
            ``(N,)`` floating per-sample reward, larger = better; detached here.
        entropy_weight : float
            $\lambda_H \ge 0$. Default 0.01.
        valid : Tensor, optional
            ``(N,)`` bool, True = the sample counts (e.g. agents with a valid history).

        Returns
        -------
        Tensor
            Scalar; a graph-connected zero when nothing is valid.
        """
        if not isinstance(view, AugmentedView):
            raise TypeError(f"view must be an AugmentedView, got {type(view).__name__}")
        log_prob, entropy = view.log_prob, view.entropy
        n = log_prob.shape[0]
        check_features("reward", reward, "(N,)", 1)
        if reward.shape[0] != n:
            raise ValueError(f"reward must be ({n},) to match view, got {tuple(reward.shape)}")
        weight = check_non_negative("entropy_weight", entropy_weight)
        keep = check_valid("valid", valid, (n,), log_prob.device)
        reward = reward.detach().to(log_prob.dtype)
        batch_rewards = distributed.gather_concat(reward[keep])
        if batch_rewards.numel() == 0:
            return connected_zero(log_prob, entropy)
        batch_mean = batch_rewards.mean().to(self.baseline.dtype)
        baseline = self.baseline if int(self.baseline_steps) > 0 else batch_mean
        if not bool(keep.any()):
            loss = connected_zero(log_prob, entropy)
        else:
            advantage = reward[keep] - baseline.to(log_prob.dtype)
            loss = -(advantage * log_prob[keep]).mean() - weight * entropy[keep].mean()
        if self.training:
            with torch.no_grad():
                if int(self.baseline_steps) == 0:
                    self.baseline.copy_(batch_mean)
                else:
                    self.baseline.mul_(self.baseline_momentum).add_(
                        (1 - self.baseline_momentum) * batch_mean
                    )
                self.baseline_steps += 1
        return loss

    def extra_repr(self) -> str:
        return (
            f"num_attributes={self.num_attributes}, hidden={self.hidden}, "
            f"max_simplify={self.max_simplify}, max_shift={self.max_shift}, "
            f"min_keep={self.min_keep}, min_subset={self.min_subset}, "
            f"intensity_std={self.intensity_std}, baseline_momentum={self.baseline_momentum}, "
            f"simplify_fill={self.simplify_fill!r}"
        )

    # ------------------------------------------------------------------------ internals

    def _outputs(self, attributes: Tensor) -> tuple[Tensor, Tensor]:
        """Strategy logits and intensity locations (logit space), both ``(N, 4)``."""
        first = self.phi_aug.strategy[0]
        assert isinstance(first, nn.Linear)
        weight = first.weight
        return self.phi_aug(attributes.to(device=weight.device, dtype=weight.dtype))

    def _augment(
        self,
        traj: Tensor,
        valid: Tensor,
        strategy: Tensor,
        intensity: Tensor,
        generator: torch.Generator | None,
    ) -> tuple[Tensor, Tensor]:
        """Run each strategy on the agents that drew it, in `Strategy` order."""
        out_traj = torch.zeros_like(traj)
        out_valid = torch.zeros_like(valid)
        level = intensity.detach().to(torch.float64).clamp(0.0, 1.0)
        for kind in Strategy:
            chosen = (strategy == kind).nonzero().squeeze(1)
            if chosen.numel() == 0:
                continue
            part_traj, part_valid, part_level = traj[chosen], valid[chosen], level[chosen]
            if kind == Strategy.SIMPLIFY:
                epsilon = part_level * self.max_simplify
                result = functional._simplify(part_traj, part_valid, epsilon, self.simplify_fill)
            elif kind == Strategy.SHIFT:
                magnitude = part_level * self.max_shift
                result = functional._shift(part_traj, part_valid, magnitude, generator)
            elif kind == Strategy.MASK:
                keep_prob = 1 - part_level * (1 - self.min_keep)
                result = functional._random_mask(part_traj, part_valid, keep_prob, generator)
            else:
                ratio = 1 - part_level * (1 - self.min_subset)
                result = functional._subset(part_traj, part_valid, ratio, generator)
            out_traj = out_traj.index_copy(0, chosen, result[0])
            out_valid = out_valid.index_copy(0, chosen, result[1])
        return out_traj, out_valid


class _StrategyGenerator(nn.Module):
    r"""$\phi_{aug}$: attribute vector $\to$ (strategy logits, intensity locations).

    Two MLPs of the same shape (``A -> hidden -> hidden -> 4``, ReLU) read the attribute
    vector: ``strategy`` gives the logits $\ell$, ``intensity`` the logit-space locations
    $\mu$. They share no layer on purpose: whenever the reward does not depend on the
    intensity, its score-function gradient is pure noise, and through a shared trunk that noise
    disturbs the strategy features. Over 20 seeds of the learning test of
    ``tests/augment/test_augmenter.py`` at learning rate 0.02 (0.03), a shared trunk ended below
    90 % held-out accuracy on 2 (4) seeds, separate branches on 0 (1). The last layer of each
    starts at zero.
    """

    def __init__(self, num_attributes: int, hidden: int, num_strategies: int) -> None:
        super().__init__()
        self.strategy = mlp(num_attributes, hidden, num_strategies, depth=3, zero_last=True)
        self.intensity = mlp(num_attributes, hidden, num_strategies, depth=3, zero_last=True)

    def forward(self, attributes: Tensor) -> tuple[Tensor, Tensor]:
        """``(N, A)`` attributes to ``(N, 4)`` logits and ``(N, 4)`` intensity locations."""
        return self.strategy(attributes), self.intensity(attributes)
