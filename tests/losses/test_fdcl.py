"""FDCLLoss: focused decoupled supervised contrastive loss on pseudo-labels (paper Algorithm 2).
Each value is re-derived by the literal loop in ``oracles.fdcl_oracle``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import pytest
import torch
from hypothesis import example, given
from hypothesis import strategies as st
from oracles import dscl_oracle, fdcl_oracle
from torch.nn.functional import normalize

from longtail_contrast import FDCLLoss
from longtail_contrast.losses.fdcl import _fdcl_from_similarity

F64 = torch.float64
TOL = {"rtol": 1e-6, "atol": 1e-6}
EXACT = {"rtol": 1e-9, "atol": 1e-9}  # for invariances that hold exactly in float64
DEFAULTS: dict[str, Any] = {
    "temperature": 0.1,
    "alpha": 1 / 7,
    "focusing": 1.0,
    "weighting": "logit",
    "denominator": "decoupled",
    "detach_focus": True,
}


# ---------------------------------------------------------------------------- helpers


def two_views(n: int, d: int, seed: int, noise: float = 0.5) -> torch.Tensor:
    """(N, 2, D) float64 features whose two views are noisy copies of one vector."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(n, 1, d, generator=g, dtype=F64)
    return base + noise * torch.randn(n, 2, d, generator=g, dtype=F64)


def view_major(features: torch.Tensor) -> torch.Tensor:
    """(N, 2, D) -> (2N, D): row a is view a // N of sample a % N."""
    return torch.cat([features[:, 0], features[:, 1]], dim=0)


def leaf_similarity(features: torch.Tensor) -> torch.Tensor:
    unit = normalize(view_major(features), dim=1)
    return (unit @ unit.T).detach().requires_grad_()


@dataclass
class FdclCase:
    options: dict[str, Any]
    features: torch.Tensor
    labels: torch.Tensor
    mask: torch.Tensor | None

    def module(self, **overrides: Any) -> FDCLLoss:
        return FDCLLoss(**{"reduction": "none", **self.options, **overrides})

    def oracle(self, features: torch.Tensor | None = None) -> torch.Tensor:
        return fdcl_oracle(
            self.features if features is None else features,
            self.labels,
            valid=self.mask,
            **self.options,
        )


@st.composite
def fdcl_cases(draw: st.DrawFn, *, with_masks: bool = True) -> FdclCase:
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 7))
    d = draw(st.integers(2, 5))
    # labels from {-1, 0, 1, 2}: "no pseudo-label", shared classes and singletons all occur
    labels = draw(st.lists(st.sampled_from([-1, 0, 1, 2]), min_size=n, max_size=n))
    mask = None
    if with_masks and draw(st.booleans()):
        mask = torch.tensor(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    options = {
        "temperature": draw(st.sampled_from([0.05, 0.1, 0.5, 1.0])),
        "alpha": draw(st.sampled_from([1 / 7, 0.3, 0.5, 0.9])),
        "focusing": draw(st.sampled_from([0.0, 1.0, 2.5])),
        "weighting": draw(st.sampled_from(["logit", "log_prob"])),
        "denominator": draw(st.sampled_from(["decoupled", "full"])),
        "detach_focus": draw(st.booleans()),
    }
    return FdclCase(options, two_views(n, d, seed), torch.tensor(labels), mask)


# ---------------------------------------------------------------------------- the oracle


@given(case=fdcl_cases())
def test_per_anchor_loss_matches_the_literal_oracle(case: FdclCase) -> None:
    got = case.module()(case.features, case.labels, valid=case.mask)
    torch.testing.assert_close(got, case.oracle(), **TOL)


@given(case=fdcl_cases())
def test_gradients_match_the_literal_oracle(case: FdclCase) -> None:
    n = case.features.shape[0]
    coefficients = torch.linspace(0.5, 1.5, 2 * n, dtype=F64).reshape(n, 2)
    f_lib = case.features.clone().requires_grad_()
    f_ref = case.features.clone().requires_grad_()
    (case.module()(f_lib, case.labels, valid=case.mask) * coefficients).sum().backward()
    expected = case.oracle(f_ref)
    (expected * coefficients + 0.0 * f_ref.sum()).sum().backward()
    torch.testing.assert_close(f_lib.grad, f_ref.grad, **TOL)


def test_defaults_are_the_documented_ones() -> None:
    features, labels = two_views(6, 4, seed=1), torch.tensor([0, 0, 1, -1, 1, 2])
    expected = fdcl_oracle(features, labels, **DEFAULTS).mean()
    torch.testing.assert_close(FDCLLoss()(features, labels), expected, **TOL)


@given(
    seed=st.integers(0, 2**31 - 1),
    labels=st.lists(st.sampled_from([-1, 0, 1, 2]), min_size=1, max_size=8),
    alpha=st.sampled_from([1 / 7, 0.2, 0.5, 0.8]),
    temperature=st.sampled_from([0.07, 0.1, 0.5]),
)
def test_log_prob_full_denominator_without_focus_is_dscl(
    seed: int, labels: list[int], alpha: float, temperature: float
) -> None:
    features = two_views(len(labels), 4, seed)
    loss = FDCLLoss(
        temperature=temperature,
        alpha=alpha,
        focusing=0.0,
        weighting="log_prob",
        denominator="full",
    )
    expected = dscl_oracle(features, torch.tensor(labels), temperature=temperature, alpha=alpha)
    torch.testing.assert_close(loss(features, torch.tensor(labels)), expected, **TOL)


# ---------------------------------------------------------------------------- single positive


def single_positive_loss(
    features: torch.Tensor,
    sample: int,
    view: int,
    *,
    temperature: float,
    focusing: float,
    weighting: str,
) -> float:
    """Anchor with only its other view as positive; every other sample's views are negatives."""
    unit = normalize(view_major(features), dim=1)
    n = features.shape[0]
    a, t = view * n + sample, (1 - view) * n + sample
    s = unit[a] @ unit.T
    s_pos = float(s[t])
    log_den = float(torch.logsumexp(torch.cat([s[:a], s[a + 1 :]]) / temperature, dim=0))
    w = max(1.0 - s_pos, 0.0) ** focusing
    if weighting == "logit":
        return -(w * s_pos / temperature - log_den)
    return -w * (s_pos / temperature - log_den)


@pytest.mark.parametrize("weighting", ["logit", "log_prob"])
@pytest.mark.parametrize("denominator", ["decoupled", "full"])
@pytest.mark.parametrize("focusing", [0.0, 1.0, 2.5])
def test_unlabelled_or_lonely_samples_have_only_their_other_view_as_positive(
    weighting: str, denominator: str, focusing: float
) -> None:
    # samples 0 and 4 have no pseudo-label (each its own class, negatives of each other),
    # sample 3 is alone in class 1; samples 1 and 2 share class 0.
    features = two_views(5, 4, seed=2)
    labels = torch.tensor([-1, 0, 0, 1, -1])
    loss = FDCLLoss(
        temperature=0.1,
        alpha=0.3,
        focusing=focusing,
        weighting=weighting,
        denominator=denominator,
        reduction="none",
    )
    got = loss(features, labels)
    for sample in (0, 3, 4):
        for view in (0, 1):
            expected = single_positive_loss(
                features, sample, view, temperature=0.1, focusing=focusing, weighting=weighting
            )
            assert float(got[sample, view]) == pytest.approx(expected, rel=1e-9), (sample, view)


def test_shared_class_changes_the_loss_of_its_members_only() -> None:
    features = two_views(4, 3, seed=3)
    apart = FDCLLoss(reduction="none")(features, torch.tensor([0, 1, 2, 3]))
    together = FDCLLoss(reduction="none")(features, torch.tensor([0, 1, 2, 1]))
    assert not torch.allclose(apart[[1, 3]], together[[1, 3]])
    # samples 0 and 2 see samples 1 and 3 as negatives either way
    torch.testing.assert_close(apart[[0, 2]], together[[0, 2]], **EXACT)


# ---------------------------------------------------------------------------- gradient signs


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


# ---------------------------------------------------------------------------- large weights


def test_large_class_weights_stay_finite_and_exact() -> None:
    # alpha = 0.999 with |P_i| = 37: w_r(q_i+) = 0.999 * 38 ~ 38, so w s / tau reaches ~380 at
    # tau = 0.1, beyond exp's float32 range (88): only a log-space computation stays finite.
    labels = torch.tensor([0] * 38 + [1, 2])
    features = two_views(40, 4, seed=4, noise=0.05)
    loss = FDCLLoss(alpha=0.999, focusing=0.0, reduction="none")
    expected = fdcl_oracle(features, labels, **{**DEFAULTS, "alpha": 0.999, "focusing": 0.0})
    f32 = features.float().requires_grad_()
    value = loss(f32, labels)
    value.sum().backward()
    assert torch.isfinite(value).all()
    assert torch.isfinite(f32.grad).all()
    torch.testing.assert_close(value, expected.float(), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("weighting", ["logit", "log_prob"])
@pytest.mark.parametrize("denominator", ["decoupled", "full"])
def test_tiny_temperature_stays_finite(weighting: str, denominator: str) -> None:
    labels = torch.tensor([0, 0, 0, 1, 1, -1, 2, 0])
    features = two_views(8, 4, seed=5).float().requires_grad_()
    loss = FDCLLoss(temperature=1e-3, alpha=0.9, weighting=weighting, denominator=denominator)
    value = loss(features, labels)
    value.backward()
    assert torch.isfinite(value)
    assert torch.isfinite(features.grad).all()


def test_hundreds_of_same_class_positives_stay_finite() -> None:
    labels = torch.zeros(300, dtype=torch.long)
    labels[:5] = 1
    features = two_views(300, 8, seed=6, noise=0.1).float().requires_grad_()
    value = FDCLLoss(alpha=0.999, focusing=0.0, temperature=0.05)(features, labels)
    value.backward()
    assert torch.isfinite(value)
    assert torch.isfinite(features.grad).all()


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


# ---------------------------------------------------------------------------- structure


@given(case=fdcl_cases(), data=st.data())
def test_permuting_the_batch_permutes_the_per_anchor_loss(
    case: FdclCase, data: st.DataObject
) -> None:
    n = case.features.shape[0]
    perm = torch.tensor(data.draw(st.permutations(range(n)), label="perm"))
    loss = case.module()
    plain = loss(case.features, case.labels, valid=case.mask)
    mask = None if case.mask is None else case.mask[perm]
    permuted = loss(case.features[perm], case.labels[perm], valid=mask)
    torch.testing.assert_close(permuted, plain[perm], **EXACT)


@given(case=fdcl_cases())
def test_swapping_the_two_views_swaps_the_output_columns(case: FdclCase) -> None:
    loss = case.module()
    plain = loss(case.features, case.labels, valid=case.mask)
    swapped = loss(case.features.flip(1), case.labels, valid=case.mask)
    torch.testing.assert_close(swapped, plain.flip(1), **EXACT)


@given(case=fdcl_cases(with_masks=False), data=st.data())
def test_masked_samples_are_left_out_entirely(case: FdclCase, data: st.DataObject) -> None:
    n = case.features.shape[0]
    mask = torch.tensor(data.draw(st.lists(st.booleans(), min_size=n, max_size=n), label="mask"))
    loss = case.module()
    masked = loss(case.features, case.labels, valid=mask)
    assert torch.equal(masked[~mask], torch.zeros_like(masked[~mask]))
    if mask.any():
        subset = loss(case.features[mask], case.labels[mask])
        torch.testing.assert_close(masked[mask], subset, **EXACT)


@given(case=fdcl_cases())
def test_sum_and_mean_reductions_agree_with_none(case: FdclCase) -> None:
    per_anchor = case.module(reduction="none")(case.features, case.labels, valid=case.mask)
    n = case.features.shape[0]
    n_valid = n if case.mask is None else int(case.mask.sum())
    total = case.module(reduction="sum")(case.features, case.labels, valid=case.mask)
    mean = case.module(reduction="mean")(case.features, case.labels, valid=case.mask)
    assert per_anchor.shape == (n, 2)
    assert total.shape == mean.shape == ()
    torch.testing.assert_close(total, per_anchor.sum(), **TOL)
    torch.testing.assert_close(mean, per_anchor.sum() / max(2 * n_valid, 1), **TOL)


@pytest.mark.parametrize("reduction", ["mean", "sum"])
@pytest.mark.parametrize("empty", ["no_samples", "all_masked"])
def test_nothing_valid_gives_a_graph_connected_zero(reduction: str, empty: str) -> None:
    n = 0 if empty == "no_samples" else 3
    features = torch.randn(n, 2, 4, requires_grad=True)
    value = FDCLLoss(reduction=reduction)(
        features, torch.zeros(n, dtype=torch.long), valid=torch.zeros(n, dtype=torch.bool)
    )
    assert value.shape == ()
    assert value.item() == 0.0
    assert value.requires_grad
    value.backward()
    assert torch.equal(features.grad, torch.zeros_like(features))


def test_nothing_valid_with_no_reduction_gives_zeros() -> None:
    value = FDCLLoss(reduction="none")(
        torch.randn(3, 2, 4), torch.tensor([0, 1, 0]), valid=torch.zeros(3, dtype=torch.bool)
    )
    assert torch.equal(value, torch.zeros(3, 2))


def test_inputs_are_not_mutated() -> None:
    features = two_views(5, 4, seed=8).requires_grad_()
    labels = torch.tensor([0, -1, 0, 1, 1])
    mask = torch.tensor([True, True, False, True, True])
    before = [t.detach().clone() for t in (features, labels, mask)]
    FDCLLoss()(features, labels, valid=mask).backward()
    for tensor, snapshot in zip((features, labels, mask), before, strict=True):
        assert torch.equal(tensor.detach(), snapshot)


# ---------------------------------------------------------------------------- precision


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_autocast_gives_a_float32_result_computed_in_float32(dtype: torch.dtype) -> None:
    torch.manual_seed(0)
    encoder = torch.nn.Linear(6, 8)
    x = torch.randn(12, 2, 6)
    labels = torch.tensor([0, 0, 1, 1, 1, 2, -1, 0, 2, 1, 0, -1])
    loss = FDCLLoss()
    with torch.autocast("cpu", dtype=dtype):
        features = encoder(x)
        assert features.dtype == dtype
        value = loss(features, labels)
    assert value.dtype == torch.float32
    assert torch.isfinite(value)
    # the same low-precision features upcast: only the loss's own arithmetic differs
    torch.testing.assert_close(value, loss(features.float(), labels), rtol=1e-4, atol=1e-5)
    # and close to a full float32 run
    torch.testing.assert_close(value, loss(encoder(x), labels), rtol=1e-2, atol=1e-2)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_low_precision_inputs_give_a_float32_result(dtype: torch.dtype) -> None:
    features = two_views(6, 4, seed=9).to(dtype)
    labels = torch.tensor([0, 0, 1, -1, 1, 1])
    value = FDCLLoss()(features, labels)
    assert value.dtype == torch.float32
    assert torch.isfinite(value)
    torch.testing.assert_close(value, FDCLLoss()(features.float(), labels), rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------------------- validation


def _good() -> dict[str, Any]:
    return {"features": torch.randn(4, 2, 3), "labels": torch.tensor([0, 1, 0, -1])}


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"features": torch.randn(4, 3)}, "features"),
        ({"features": torch.randn(4, 2, 3, 1)}, "features"),
        ({"features": torch.randn(4, 3, 3)}, "features"),
        ({"features": torch.randn(4, 1, 3)}, "features"),
        ({"features": torch.full((4, 2, 3), float("nan"))}, "features"),
        ({"features": torch.tensor([[[float("inf"), 0.0, 1.0]] * 2] * 4)}, "features"),
        ({"labels": torch.tensor([[0, 1, 0, -1]])}, "labels"),
        ({"labels": torch.tensor([0, 1, 0])}, "labels"),
        ({"valid": torch.ones(3, dtype=torch.bool)}, "valid"),
    ],
)
def test_bad_forward_input_raises_value_error_naming_it(change: dict[str, Any], name: str) -> None:
    kwargs = {**_good(), **change}
    with pytest.raises(ValueError, match=name):
        FDCLLoss()(kwargs.pop("features"), kwargs.pop("labels"), **kwargs)


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"labels": torch.tensor([0.0, 1.0, 0.0, 1.0])}, "labels"),
        ({"valid": torch.ones(4, dtype=torch.long)}, "valid"),
    ],
)
def test_wrong_dtype_raises_type_error_naming_it(change: dict[str, Any], name: str) -> None:
    kwargs = {**_good(), **change}
    with pytest.raises(TypeError, match=name):
        FDCLLoss()(kwargs.pop("features"), kwargs.pop("labels"), **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"temperature": 0.0}, "temperature"),
        ({"temperature": -0.5}, "temperature"),
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": 1.0}, "alpha"),
        ({"alpha": -0.2}, "alpha"),
        ({"alpha": 1.5}, "alpha"),
        ({"focusing": -0.1}, "focusing"),
        ({"weighting": "exp"}, "weighting"),
        ({"denominator": "partial"}, "denominator"),
        ({"reduction": "avg"}, "reduction"),
    ],
)
def test_bad_constructor_argument_raises_value_error_naming_it(
    kwargs: dict[str, Any], name: str
) -> None:
    with pytest.raises(ValueError, match=name):
        FDCLLoss(**kwargs)


def test_labels_below_minus_one_are_refused() -> None:
    """-1 means "no pseudo-label yet"; anything lower is a bug upstream, not a label."""
    features = torch.randn(3, 2, 4)
    FDCLLoss()(features, torch.tensor([0, -1, 1]))
    with pytest.raises(ValueError, match=r"labels must be >= 0, or -1"):
        FDCLLoss()(features, torch.tensor([0, -2, 1]))
