"""FDCLLoss (paper Algorithm 2) against the literal loop oracles, DSCL and single positives."""

from __future__ import annotations

import pytest
import torch
from _fdcl_cases import DEFAULTS, EXACT, F64, TOL, FdclCase, fdcl_cases, two_views, view_major
from hypothesis import given
from hypothesis import strategies as st
from oracles import dscl_oracle, fdcl_oracle
from torch.nn.functional import normalize

from longtail_contrast import FDCLLoss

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
