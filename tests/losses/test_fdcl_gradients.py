"""FDCLLoss gradients: signs and exact values per weighting, and detaching the focus weight."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from _fdcl_cases import DEFAULTS, EXACT, F64, TOL, FdclCase, fdcl_cases, two_views, view_major
from hypothesis import example, given
from hypothesis import strategies as st
from oracles import fdcl_oracle
from torch.nn.functional import normalize

from longtail_contrast import FDCLLoss
from longtail_contrast.losses.fdcl import _fdcl_from_similarity

# ---------------------------------------------------------------------------- gradient signs


def leaf_similarity(features: torch.Tensor) -> torch.Tensor:
    unit = normalize(view_major(features), dim=1)
    return (unit @ unit.T).detach().requires_grad_()


@st.composite
def similarity_cases(draw: st.DrawFn) -> tuple[torch.Tensor, torch.Tensor]:
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(2, 6))
    labels = draw(st.lists(st.sampled_from([-1, 0, 1]), min_size=n, max_size=n))
    noise = draw(st.sampled_from([0.1, 0.5, 1.5]))
    return leaf_similarity(two_views(n, 4, seed, noise=noise)), torch.tensor(labels)


def pair_masks(labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(2N, 2N) masks of positive pairs ({q_i+} and P_i) and negative pairs (N_i)."""
    n = labels.shape[0]
    sample = torch.arange(2 * n) % n
    lab = labels[sample]
    same_sample = sample[:, None] == sample[None, :]
    same_class = (lab[:, None] == lab[None, :]) & (lab[:, None] != -1)
    eye = torch.eye(2 * n, dtype=torch.bool)
    positive = (same_sample | same_class) & ~eye
    return positive, ~(same_sample | same_class)


def per_anchor_grads(losses: torch.Tensor, similarity: torch.Tensor) -> list[torch.Tensor]:
    """For each anchor a, dL_a/dS with the (a, t) and (t, a) entries summed into row a.

    The similarity leaf is symmetric, so whether the implementation reads row a or column a,
    the summed entry is the derivative of L_a with respect to s_at.
    """
    grads = []
    for a in range(losses.shape[0]):
        (g,) = torch.autograd.grad(losses[a], similarity, retain_graph=True)
        row = g[a] + g[:, a]
        row[a] = g[a, a]
        grads.append(row)
    return grads


def call_from_similarity(
    similarity: torch.Tensor, labels: torch.Tensor, **overrides: Any
) -> torch.Tensor:
    return _fdcl_from_similarity(similarity, labels, **{**DEFAULTS, **overrides})


@pytest.mark.parametrize("detach_focus", [True, False])
@pytest.mark.parametrize("focusing", [0.0, 1.0, 2.5])
@given(case=similarity_cases())
def test_log_prob_weighting_never_pushes_a_positive_pair_apart(
    detach_focus: bool, focusing: float, case: tuple[torch.Tensor, torch.Tensor]
) -> None:
    # dL_i/ds_it = -w_t (1 - p_t) / (tau (|P_i|+1)) - w_r dw_f/ds log(p_t) / (|P_i|+1): both
    # parts are <= 0 (dw_f/ds <= 0 and log p_t <= 0), so with or without the stop-gradient.
    similarity, labels = case
    losses = call_from_similarity(
        similarity,
        labels,
        weighting="log_prob",
        denominator="decoupled",
        focusing=focusing,
        detach_focus=detach_focus,
    )
    (grad,) = torch.autograd.grad(losses.sum(), similarity)
    positive, _ = pair_masks(labels)
    assert (grad[positive] <= 1e-12).all()


@pytest.mark.parametrize("weighting", ["logit", "log_prob"])
@pytest.mark.parametrize("denominator", ["decoupled", "full"])
@pytest.mark.parametrize("detach_focus", [True, False])
@given(case=similarity_cases())
def test_negatives_are_always_pushed_apart(
    weighting: str, denominator: str, detach_focus: bool, case: tuple[torch.Tensor, torch.Tensor]
) -> None:
    similarity, labels = case
    losses = call_from_similarity(
        similarity,
        labels,
        weighting=weighting,
        denominator=denominator,
        focusing=2.5,
        detach_focus=detach_focus,
    )
    (grad,) = torch.autograd.grad(losses.sum(), similarity)
    _, negative = pair_masks(labels)
    assert (grad[negative] >= -1e-12).all()


def decoupled_probability(
    similarity: torch.Tensor, negative: torch.Tensor, a: int, t: int, temperature: float
) -> float:
    """p_t = exp(s_at/tau) / sum over {t} and N_a of exp(s_am/tau)."""
    logits = similarity[a].detach() / temperature
    members = negative[a].clone()
    members[t] = True
    return float(torch.exp(logits[t] - torch.logsumexp(logits[members], dim=0)))


def class_weight(
    positive: torch.Tensor, labels: torch.Tensor, a: int, t: int, alpha: float
) -> float:
    n = labels.shape[0]
    p = int(positive[a].sum()) - 1  # |P_a|: positives other than the anchor's other view
    if t % n == a % n:
        return alpha * (p + 1) if p > 0 else 1.0
    return (1.0 - alpha) * (p + 1) / p


@pytest.mark.parametrize("focusing", [0.0, 1.0, 2.5])
@given(case=similarity_cases())
def test_logit_gradient_with_detached_focus_is_p_minus_w(
    focusing: float, case: tuple[torch.Tensor, torch.Tensor]
) -> None:
    # decoupled: dL_i/ds_it = (p_t - w_t) / (tau (|P_i| + 1)) for every positive t, and
    # dL_i/ds_im = sum_t p_m^(t) / (tau (|P_i| + 1)) for every negative m.
    similarity, labels = case
    tau, alpha = 0.1, 0.3
    losses = call_from_similarity(
        similarity, labels, temperature=tau, alpha=alpha, focusing=focusing, detach_focus=True
    )
    positive, negative = pair_masks(labels)
    for a, grad in enumerate(per_anchor_grads(losses, similarity)):
        count = int(positive[a].sum())  # |P_a| + 1
        for t in torch.nonzero(positive[a]).flatten().tolist():
            s = float(similarity[a, t].detach())
            w = class_weight(positive, labels, a, t, alpha) * max(1.0 - s, 0.0) ** focusing
            p_t = decoupled_probability(similarity, negative, a, t, tau)
            assert float(grad[t]) == pytest.approx((p_t - w) / (tau * count), rel=1e-5, abs=1e-9)
        for m in torch.nonzero(negative[a]).flatten().tolist():
            pushes = sum(
                math.exp(float(similarity[a, m].detach() / tau))
                / math.exp(float(similarity[a, t].detach() / tau))
                * decoupled_probability(similarity, negative, a, t, tau)
                for t in torch.nonzero(positive[a]).flatten().tolist()
            )
            assert float(grad[m]) == pytest.approx(pushes / (tau * count), rel=1e-5, abs=1e-9)


@pytest.mark.parametrize("focusing", [1.0, 2.5])
@given(case=similarity_cases())
@example(case=(leaf_similarity(two_views(4, 4, seed=0, noise=0.1)), torch.tensor([0, 0, 1, -1])))
def test_undetached_focus_pushes_positives_above_one_over_one_plus_eta_apart(
    focusing: float, case: tuple[torch.Tensor, torch.Tensor]
) -> None:
    # Through the focus weight the numerator w_r (1-s)^eta s / tau has the derivative
    # w_r (1-s)^(eta-1) (1 - s - eta s) / tau, negative for s > 1/(1+eta): the loss then pushes
    # that (easy) positive apart. With detach_focus=True the numerator derivative is w_t / tau > 0
    # for every positive, which is why the stop-gradient is the default.
    similarity, labels = case
    tau, alpha = 0.1, 0.3
    threshold = 1.0 / (1.0 + focusing)
    positive, negative = pair_masks(labels)
    for detach_focus in (True, False):
        losses = call_from_similarity(
            similarity,
            labels,
            temperature=tau,
            alpha=alpha,
            focusing=focusing,
            detach_focus=detach_focus,
        )
        for a, grad in enumerate(per_anchor_grads(losses, similarity)):
            count = int(positive[a].sum())
            for t in torch.nonzero(positive[a]).flatten().tolist():
                s = float(similarity[a, t].detach())
                w_r = class_weight(positive, labels, a, t, alpha)
                p_t = decoupled_probability(similarity, negative, a, t, tau)
                # the numerator's share of dL_a/ds_at (the denominator's is p_t / (tau count))
                numerator_part = float(grad[t]) - p_t / (tau * count)
                if detach_focus:
                    expected = -w_r * max(1.0 - s, 0.0) ** focusing / (tau * count)
                else:
                    expected = -w_r * max(1 - s, 0.0) ** (focusing - 1) * (1 - s - focusing * s)
                    expected /= tau * count
                assert numerator_part == pytest.approx(expected, rel=1e-5, abs=1e-9)
                if detach_focus:
                    assert numerator_part <= 0.0  # always pulls
                elif s > threshold + 1e-6:
                    assert numerator_part > 0.0  # pushes the easy positive apart
                    assert float(grad[t]) > 0.0
                elif s < threshold - 1e-6:
                    assert numerator_part < 0.0


def test_logit_weighting_can_push_an_easy_positive_apart_even_with_detached_focus() -> None:
    # One sample, no negatives: p_t = 1 and w_t = (1 - s)^eta < 1, so dL/ds = (1 - w)/tau > 0.
    features = torch.tensor([[[1.0, 0.0], [0.9, math.sqrt(1 - 0.81)]]], dtype=F64)
    similarity = leaf_similarity(features)
    losses = call_from_similarity(similarity, torch.tensor([-1]), focusing=1.0)
    (grad,) = torch.autograd.grad(losses.sum(), similarity)
    assert float(grad[0, 1] + grad[1, 0]) == pytest.approx(2 * (1 - 0.1) / 0.1, rel=1e-9)
    (grad,) = torch.autograd.grad(
        call_from_similarity(similarity, torch.tensor([-1]), weighting="log_prob").sum(),
        similarity,
    )
    assert float(grad[0, 1] + grad[1, 0]) == pytest.approx(0.0, abs=1e-12)  # log p_t = 0


@given(case=fdcl_cases(with_masks=False))
def test_similarity_function_matches_the_module(case: FdclCase) -> None:
    n = case.features.shape[0]
    per_anchor = _fdcl_from_similarity(leaf_similarity(case.features), case.labels, **case.options)
    module = case.module()(case.features, case.labels)
    torch.testing.assert_close(per_anchor.reshape(2, n).T, module, **TOL)


# ---------------------------------------------------------------------------- focus detaching


@pytest.mark.parametrize("weighting", ["logit", "log_prob"])
@pytest.mark.parametrize("focusing", [0.25, 0.5])
def test_fractional_focusing_without_stop_gradient_has_finite_gradients(
    weighting: str, focusing: float
) -> None:
    # No positive pair has similarity 1, so (1 - s)^eta is differentiable at every positive;
    # the anchor's similarity with itself (exactly 1) is not a positive and must not leak in.
    features = two_views(6, 4, seed=10)
    labels = torch.tensor([0, 0, 1, 1, -1, 2])
    f = features.clone().requires_grad_()
    loss = FDCLLoss(focusing=focusing, detach_focus=False, weighting=weighting)
    loss(f, labels).backward()
    assert torch.isfinite(f.grad).all()
    f_ref = features.clone().requires_grad_()
    fdcl_oracle(
        f_ref,
        labels,
        **{**DEFAULTS, "focusing": focusing, "detach_focus": False, "weighting": weighting},
    ).mean().backward()
    torch.testing.assert_close(f.grad, f_ref.grad, **TOL)


def test_detach_focus_changes_the_gradient_not_the_value() -> None:
    features, labels = two_views(5, 4, seed=7), torch.tensor([0, 0, 1, 1, -1])
    values, grads = [], []
    for detach in (True, False):
        f = features.clone().requires_grad_()
        value = FDCLLoss(focusing=2.0, detach_focus=detach)(f, labels)
        value.backward()
        values.append(value.detach())
        grads.append(f.grad)
    torch.testing.assert_close(values[0], values[1], **EXACT)
    assert not torch.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-6)
