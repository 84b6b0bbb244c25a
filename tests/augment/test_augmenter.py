"""AttributeGuidedAugmenter: the dynamic strategy generator phi_aug (paper §3.4.1)
trained by REINFORCE through policy_loss."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast.augment import (
    AttributeGuidedAugmenter,
    AugmentedView,
    Strategy,
    random_mask,
    simplify,
    subset,
)

# ---------------------------------------------------------------------------- helpers


def histories(n: int, steps: int = 8, seed: int = 0, drop: float = 0.0):
    generator = torch.Generator().manual_seed(seed)
    traj = torch.randn(n, steps, 2, generator=generator).cumsum(dim=1)
    valid = torch.rand(n, steps, generator=generator) >= drop
    return traj * valid.unsqueeze(2), valid


def forced(strategy: Strategy, intensity: float, **options: float) -> AttributeGuidedAugmenter:
    """An augmenter whose policy always picks ``strategy`` at (median) ``intensity``."""
    augmenter = AttributeGuidedAugmenter(**options)
    with torch.no_grad():
        augmenter.phi_aug.strategy[-1].bias[int(strategy)] = 50.0
        clipped = min(max(intensity, 1e-6), 1 - 1e-6)
        augmenter.phi_aug.intensity[-1].bias[int(strategy)] = math.log(clipped / (1 - clipped))
    return augmenter


def favoured_strategy(attributes: torch.Tensor) -> torch.Tensor:
    """Shift where collision risk y_r dominates, Simplify where state complexity y_s does."""
    return torch.where(attributes[:, 1] > attributes[:, 2], int(Strategy.SHIFT), 0)


# ---------------------------------------------------------------------------- it learns


def test_generator_learns_attribute_dependent_strategies_from_the_reward() -> None:
    torch.manual_seed(0)
    augmenter = AttributeGuidedAugmenter()
    optimiser = torch.optim.Adam(augmenter.parameters(), lr=0.01)
    generator = torch.Generator().manual_seed(0)
    traj, valid = histories(128, steps=6)
    for _ in range(300):
        attributes = torch.randn(128, 3, generator=generator)
        view = augmenter(traj, valid, attributes, generator)
        reward = (view.strategy == favoured_strategy(attributes)).float()
        optimiser.zero_grad()
        augmenter.policy_loss(view, reward).backward()
        optimiser.step()

    augmenter.eval()
    held_out = torch.randn(1000, 3, generator=torch.Generator().manual_seed(123))
    held_traj, held_valid = histories(1000, steps=6, seed=1)
    view = augmenter(held_traj, held_valid, held_out)
    favoured = favoured_strategy(held_out)
    for kind in (Strategy.SHIFT, Strategy.SIMPLIFY):
        chosen = view.strategy[favoured == kind]
        assert (chosen == kind).float().mean() > 0.9, kind.name


# ---------------------------------------------------------------------------- modes


def test_eval_mode_picks_the_most_probable_strategy_deterministically() -> None:
    augmenter = AttributeGuidedAugmenter()
    torch.nn.init.normal_(augmenter.phi_aug.strategy[-1].weight)
    augmenter.eval()
    traj, valid = histories(200)
    attributes = torch.randn(200, 3)
    first = augmenter(traj, valid, attributes, torch.Generator().manual_seed(1))
    second = augmenter(traj, valid, attributes, torch.Generator().manual_seed(2))
    probabilities, intensities = augmenter.policy(attributes)
    assert torch.equal(first.strategy, probabilities.argmax(dim=1))
    assert torch.equal(first.strategy, second.strategy)
    assert torch.equal(first.intensity, second.intensity)
    expected = intensities.gather(1, first.strategy.unsqueeze(1)).squeeze(1)
    torch.testing.assert_close(first.intensity, expected)
    again = augmenter(traj, valid, attributes, torch.Generator().manual_seed(1))
    assert torch.equal(first.traj, again.traj) and torch.equal(first.valid, again.valid)


def test_training_mode_samples_strategies_and_intensities() -> None:
    augmenter = AttributeGuidedAugmenter()  # uniform policy at initialisation
    traj, valid = histories(2000)
    attributes = torch.randn(2000, 3)
    first = augmenter(traj, valid, attributes, torch.Generator().manual_seed(1))
    counts = torch.bincount(first.strategy, minlength=4).float() / 2000
    assert ((counts - 0.25).abs() < 0.04).all()
    assert first.intensity.std() > 0.05  # logit-normal around 0.5, not a constant
    second = augmenter(traj, valid, attributes, torch.Generator().manual_seed(2))
    assert not torch.equal(first.strategy, second.strategy)
    repeat = augmenter(traj, valid, attributes, torch.Generator().manual_seed(1))
    for got, expected in zip(repeat, first, strict=True):
        assert torch.equal(got, expected)


def test_the_view_is_the_chosen_augmentation_at_the_mapped_intensity() -> None:
    traj, valid = histories(40, steps=10, drop=0.2)
    attributes = torch.randn(40, 3)
    view = forced(Strategy.SIMPLIFY, 0.6, max_simplify=2.0).eval()(traj, valid, attributes)
    expected = simplify(traj, valid, view.intensity.double() * 2.0)
    assert torch.equal(view.traj, expected[0]) and torch.equal(view.valid, expected[1])
    torch.testing.assert_close(view.intensity, torch.full((40,), 0.6))

    view = forced(Strategy.MASK, 1.0, min_keep=0.25).eval()(
        traj, valid, attributes, torch.Generator().manual_seed(0)
    )
    keep_prob = 1 - view.intensity.double() * 0.75
    expected = random_mask(traj, valid, keep_prob, torch.Generator().manual_seed(0))
    assert torch.equal(view.valid, expected[1])

    view = forced(Strategy.SUBSET, 1.0, min_subset=0.3).eval()(traj, valid, attributes)
    ratio = 1 - view.intensity.double() * 0.7
    assert torch.equal(view.valid.sum(dim=1), subset(traj, valid, ratio)[1].sum(dim=1))


@given(
    max_shift=st.floats(0.0, 5.0),
    intensity=st.floats(0.0, 1.0),
    training=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_shift_never_exceeds_max_shift(
    max_shift: float, intensity: float, training: bool, seed: int
) -> None:
    augmenter = forced(Strategy.SHIFT, intensity, max_shift=max_shift).train(training)
    traj, valid = histories(64, seed=seed % 1000, drop=0.2)
    view = augmenter(traj, valid, torch.randn(64, 3), torch.Generator().manual_seed(seed))
    assert (view.strategy == Strategy.SHIFT).all()
    offset = (view.traj - traj)[valid]
    assert (offset.abs() <= max_shift + 1e-5).all()  # + float32 rounding of traj + offset


@given(seed=st.integers(0, 2**31 - 1), training=st.booleans(), drop=st.sampled_from([0.0, 0.4]))
def test_the_augmenter_never_creates_a_valid_point_or_a_nan(
    seed: int, training: bool, drop: float
) -> None:
    augmenter = AttributeGuidedAugmenter().train(training)
    torch.nn.init.normal_(augmenter.phi_aug.strategy[-1].weight, std=2.0)
    traj, valid = histories(32, seed=seed % 1000, drop=drop)
    view = augmenter(traj, valid, torch.randn(32, 3), torch.Generator().manual_seed(seed))
    assert not (view.valid & ~valid).any()
    assert (view.traj[~view.valid] == 0).all()
    assert torch.isfinite(view.traj).all()
    assert view.traj.shape == traj.shape and view.traj.dtype == traj.dtype
    assert view.strategy.dtype == torch.int64
    assert ((view.intensity >= 0) & (view.intensity <= 1)).all()


# ---------------------------------------------------------------------------- gradients


def test_log_prob_is_finite_and_its_gradient_reaches_every_layer_of_phi_aug() -> None:
    augmenter = AttributeGuidedAugmenter()
    for branch in (augmenter.phi_aug.strategy, augmenter.phi_aug.intensity):
        torch.nn.init.normal_(branch[-1].weight)  # the zero init blocks inner gradients
    traj, valid = histories(64)
    view = augmenter(traj, valid, torch.randn(64, 3), torch.Generator().manual_seed(0))
    assert torch.isfinite(view.log_prob).all() and torch.isfinite(view.entropy).all()
    view.log_prob.sum().backward()
    for name, parameter in augmenter.phi_aug.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_log_prob_is_the_strategy_log_probability_plus_the_intensity_log_density() -> None:
    augmenter = AttributeGuidedAugmenter(intensity_std=0.7)
    torch.nn.init.normal_(augmenter.phi_aug.strategy[-1].weight)
    attributes = torch.randn(16, 3)
    view = augmenter(*histories(16), attributes, torch.Generator().manual_seed(0))
    logits, location = augmenter._outputs(attributes)
    z = torch.logit(view.intensity.double())
    mu = location.gather(1, view.strategy.unsqueeze(1)).squeeze(1).double()
    density = torch.distributions.Normal(mu, 0.7).log_prob(z) - torch.log(
        view.intensity.double() * (1 - view.intensity.double())
    )
    strategy = logits.log_softmax(dim=1).gather(1, view.strategy.unsqueeze(1)).squeeze(1)
    torch.testing.assert_close(
        view.log_prob.double(), strategy.double() + density, rtol=1e-4, atol=1e-4
    )


def test_policy_loss_is_reinforce_with_baseline_and_entropy_bonus() -> None:
    augmenter = AttributeGuidedAugmenter(baseline_momentum=0.5)
    view = augmenter(*histories(8), torch.randn(8, 3), torch.Generator().manual_seed(0))
    reward = torch.arange(8.0)
    loss = augmenter.policy_loss(view, reward, entropy_weight=0.1)
    # first batch: it is its own baseline (mean 3.5), then b = 3.5
    expected = -((reward - 3.5) * view.log_prob).mean() - 0.1 * view.entropy.mean()
    torch.testing.assert_close(loss, expected)
    assert augmenter.baseline.item() == 3.5 and augmenter.baseline_steps.item() == 1
    loss = augmenter.policy_loss(view, reward + 4, entropy_weight=0.0)
    torch.testing.assert_close(loss, -((reward + 4 - 3.5) * view.log_prob).mean())
    assert augmenter.baseline.item() == pytest.approx(0.5 * 3.5 + 0.5 * 7.5)


def test_entropy_bonus_spreads_a_peaked_policy_without_reward() -> None:
    torch.manual_seed(0)
    augmenter = AttributeGuidedAugmenter()
    with torch.no_grad():
        augmenter.phi_aug.strategy[-1].bias[:] = torch.tensor([4.0, 0.0, 0.0, 0.0])
    optimiser = torch.optim.Adam(augmenter.parameters(), lr=0.05)
    traj, valid = histories(64, steps=4)
    attributes = torch.randn(64, 3)
    before = augmenter.policy(attributes)[0][:, 0].mean()
    for _ in range(30):
        view = augmenter(traj, valid, attributes, torch.Generator().manual_seed(0))
        optimiser.zero_grad()
        augmenter.policy_loss(view, torch.zeros(64), entropy_weight=1.0).backward()
        optimiser.step()
    assert augmenter.policy(attributes)[0][:, 0].mean() < before - 0.2


def test_policy_loss_mask_and_nothing_valid() -> None:
    augmenter = AttributeGuidedAugmenter()
    view = augmenter(*histories(6), torch.randn(6, 3))
    mask = torch.tensor([True, True, True, False, False, False])
    reward = torch.tensor([1.0, 2.0, 3.0, 100.0, 100.0, 100.0])
    loss = augmenter.policy_loss(view, reward, valid=mask, entropy_weight=0.0)
    expected = -((reward[:3] - 2.0) * view.log_prob[:3]).mean()
    torch.testing.assert_close(loss, expected)
    nothing = augmenter.policy_loss(view, reward, valid=torch.zeros(6, dtype=torch.bool))
    assert nothing.item() == 0 and nothing.requires_grad
    nothing.backward()  # connected to phi_aug: DDP with find_unused_parameters=False is safe


def test_eval_mode_policy_loss_leaves_the_baseline_alone() -> None:
    augmenter = AttributeGuidedAugmenter().eval()
    view = augmenter(*histories(4), torch.randn(4, 3))
    augmenter.policy_loss(view, torch.ones(4))
    assert augmenter.baseline_steps.item() == 0 and augmenter.baseline.item() == 0


def test_baseline_survives_state_dict() -> None:
    augmenter = AttributeGuidedAugmenter()
    view = augmenter(*histories(4), torch.randn(4, 3))
    augmenter.policy_loss(view, torch.tensor([1.0, 2.0, 3.0, 4.0]))
    augmenter.policy_loss(view, torch.tensor([5.0, 5.0, 5.0, 5.0]))
    state = augmenter.state_dict()
    assert {"baseline", "baseline_steps"} <= set(state)
    restored = AttributeGuidedAugmenter()
    restored.load_state_dict(state)
    assert restored.baseline.item() == augmenter.baseline.item() == pytest.approx(0.9 * 2.5 + 0.5)
    assert restored.baseline_steps.item() == 2
    attributes = torch.randn(5, 3)
    for got, expected in zip(
        restored.policy(attributes), augmenter.policy(attributes), strict=True
    ):
        assert torch.equal(got, expected)


# ---------------------------------------------------------------------------- API


def test_strategy_ids_and_view_fields() -> None:
    assert [int(s) for s in Strategy] == [0, 1, 2, 3]
    assert [s.name for s in Strategy] == ["SIMPLIFY", "SHIFT", "MASK", "SUBSET"]
    assert AugmentedView._fields == (
        "traj",
        "valid",
        "strategy",
        "intensity",
        "log_prob",
        "entropy",
    )


def test_empty_batch() -> None:
    for training in (True, False):
        augmenter = AttributeGuidedAugmenter().train(training)
        view = augmenter(
            torch.zeros(0, 5, 2), torch.zeros(0, 5, dtype=torch.bool), torch.zeros(0, 3)
        )
        assert view.strategy.shape == (0,) and view.traj.shape == (0, 5, 2)
        loss = augmenter.policy_loss(view, torch.zeros(0))
        assert loss.item() == 0


def test_valid_none_means_every_point_is_valid() -> None:
    traj, valid = histories(10)
    augmenter = AttributeGuidedAugmenter().eval()
    attributes = torch.randn(10, 3)
    with_mask = augmenter(traj, valid, attributes, torch.Generator().manual_seed(0))
    without = augmenter(traj, None, attributes, torch.Generator().manual_seed(0))
    assert torch.equal(with_mask.traj, without.traj)


@pytest.mark.parametrize(
    ("options", "name"),
    [
        ({"num_attributes": 0}, "num_attributes"),
        ({"hidden": 0}, "hidden"),
        ({"max_simplify": -1.0}, "max_simplify"),
        ({"max_shift": float("nan")}, "max_shift"),
        ({"min_keep": 0.0}, "min_keep"),
        ({"min_keep": 1.5}, "min_keep"),
        ({"min_subset": 0.0}, "min_subset"),
        ({"intensity_std": 0.0}, "intensity_std"),
        ({"baseline_momentum": 1.0}, "baseline_momentum"),
        ({"simplify_fill": "spline"}, "simplify_fill"),
    ],
)
def test_bad_constructor_arguments_raise_naming_them(options: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        AttributeGuidedAugmenter(**options)


def test_bad_forward_input_raises_naming_the_argument() -> None:
    augmenter = AttributeGuidedAugmenter()
    traj, valid = histories(4)
    with pytest.raises(ValueError, match="attributes"):
        augmenter(traj, valid, torch.randn(4, 2))
    with pytest.raises(ValueError, match="attributes"):
        augmenter(traj, valid, torch.randn(5, 3))
    nan = torch.randn(4, 3)
    nan[0, 0] = float("nan")
    with pytest.raises(ValueError, match="attributes"):
        augmenter(traj, valid, nan)
    with pytest.raises(ValueError, match="traj"):
        augmenter(traj[..., :1], valid, torch.randn(4, 3))
    with pytest.raises(TypeError, match="valid"):
        augmenter(traj, valid.float(), torch.randn(4, 3))
    view = augmenter(traj, valid, torch.randn(4, 3))
    with pytest.raises(ValueError, match="reward"):
        augmenter.policy_loss(view, torch.ones(3))
    with pytest.raises(ValueError, match="reward"):
        augmenter.policy_loss(view, torch.tensor([1.0, float("nan"), 0.0, 0.0]))
    with pytest.raises(ValueError, match="entropy_weight"):
        augmenter.policy_loss(view, torch.ones(4), entropy_weight=-1.0)
    with pytest.raises(TypeError, match="view"):
        augmenter.policy_loss(tuple(view), torch.ones(4))  # type: ignore[arg-type]


def test_the_augmenter_moves_and_casts_like_any_module() -> None:
    """Module.to / .double() call nn.Module._apply on every submodule (Lightning moves the
    model to its device): the augmenter must not shadow it."""
    augmenter = AttributeGuidedAugmenter()
    moved = augmenter.to("cpu").double()
    assert moved is augmenter
    assert all(p.dtype == torch.float64 for p in augmenter.parameters())
