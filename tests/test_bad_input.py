"""Bad and extreme input, as a new user tries it: every case either raises one clear error that
names the user's argument, or gives a defined finite value; none is accepted silently.

The cases are those of the robustness review (issue 17), grouped as it grouped them: inputs
that were accepted silently, errors that were obscure, and finite inputs that gave inf or NaN.
Whether a failed call leaves state untouched is `test_failed_calls.py`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch import nn

from longtail_contrast import (
    AMCLLoss,
    AttributeGuidedAugmenter,
    AttributeHeads,
    CosineMomentumSchedule,
    EvolvingFeatureClustering,
    FDCLLoss,
    LongTailObjective,
    MomentumEncoder,
    PseudoLabelBalancedSampler,
    agent_indices,
    attribute_loss,
    metrics,
)
from longtail_contrast.attributes import (
    AttributeNormalizer,
    CategoryThresholds,
    collision_risk,
    prediction_error,
    state_category,
    state_complexity,
    tail_mask,
    tail_subsets,
)
from longtail_contrast.augment import shift

NAN = math.nan


def objective() -> LongTailObjective:
    return LongTailObjective(nn.Linear(4, 8), 8, 32, queue_size=16, num_negatives=4)


def sampler() -> PseudoLabelBalancedSampler:
    return PseudoLabelBalancedSampler(lambda: torch.tensor([0, 1, -2]), 3)


def flat(scene_indices: list[int] | torch.Tensor, max_agents: int = 4) -> torch.Tensor:
    return agent_indices(torch.tensor([0, 0, 1]), scene_indices, max_agents)  # type: ignore[arg-type]


def trajectories(n: int = 2, steps: int = 5, value: float = 0.0) -> torch.Tensor:
    return torch.full((n, steps, 2), value)


# (case, call, exception, message): each call must raise exactly this
REFUSED: list[tuple[str, Callable[[], object], type[Exception], str]] = [
    # accepted silently before
    ("AMCLLoss(dim=16.7)", lambda: AMCLLoss(16.7), TypeError, "dim must be an integer"),
    ("sampler label -2", lambda: list(sampler()), ValueError, "label of -2"),
    ("agent_indices scene -1", lambda: flat(torch.tensor([-1, 0])), ValueError, "scene_indices"),
    ("agent_indices scene 2**62", lambda: flat(torch.tensor([0, 2**62])), ValueError, "overflow"),
    (
        "collision_risk(contact_distance=inf)",
        lambda: collision_risk(
            trajectories(), trajectories().unsqueeze(1), 0.5, contact_distance=math.inf
        ),
        ValueError,
        "contact_distance",
    ),
    (
        "CategoryThresholds(max_acceleration=nan)",
        lambda: CategoryThresholds(max_acceleration=NAN),
        ValueError,
        "max_acceleration",
    ),
    (
        "miss_rate(threshold=nan)",
        lambda: metrics.miss_rate(trajectories().unsqueeze(1), trajectories(), threshold=NAN),
        ValueError,
        "threshold",
    ),
    (
        "miss_rate(threshold=-1)",
        lambda: metrics.miss_rate(trajectories().unsqueeze(1), trajectories(), threshold=-1),
        ValueError,
        "threshold",
    ),
    (
        "category_table float categories",
        lambda: metrics.category_table({"m": torch.ones(3)}, torch.tensor([0.0, 1.0, 2.0])),
        TypeError,
        "categories must be an integer tensor",
    ),
    (
        "category_table category 9",
        lambda: metrics.category_table({"m": torch.ones(3)}, torch.tensor([0, 1, 9])),
        ValueError,
        "StateCategory values",
    ),
    # obscure errors before
    ("AMCLLoss(dim=nan)", lambda: AMCLLoss(NAN), TypeError, "dim must be an integer"),
    (
        "EFC(num_clusters=nan)",
        lambda: EvolvingFeatureClustering(10, 4, num_clusters=NAN),
        TypeError,
        "num_clusters must be an integer",
    ),
    (
        "efc.recluster_if_due(nan)",
        lambda: EvolvingFeatureClustering(10, 4).recluster_if_due(NAN),
        TypeError,
        "epoch must be an integer",
    ),
    ("sampler.set_epoch(nan)", lambda: sampler().set_epoch(NAN), TypeError, "epoch must be"),
    (
        "objective.on_epoch_end(nan)",
        lambda: objective().on_epoch_end(NAN),
        TypeError,
        "epoch must be an integer",
    ),
    (
        "MomentumEncoder(schedule=None)",
        lambda: MomentumEncoder(nn.Linear(2, 2), None),  # type: ignore[arg-type]
        TypeError,
        "schedule must be",
    ),
    (
        "EFC(bank_dtype='float16')",
        lambda: EvolvingFeatureClustering(10, 4, bank_dtype="float16"),  # type: ignore[arg-type]
        ValueError,
        "bank_dtype must be a floating torch.dtype",
    ),
    ("agent_indices list", lambda: flat([0, 1]), TypeError, "scene_indices must be an integer"),
    (
        "tail_subsets list",
        lambda: tail_subsets([1.0, 2.0, 3.0]),  # type: ignore[arg-type]
        TypeError,
        "values must be a torch.Tensor",
    ),
    (
        "objective epochs=0 names epochs",
        lambda: LongTailObjective(nn.Linear(4, 8), 8, 32, epochs=0),
        ValueError,
        "^epochs must be",
    ),
    (
        "objective efc_seed=-1 names efc_seed",
        lambda: LongTailObjective(nn.Linear(4, 8), 8, 32, efc_seed=-1),
        ValueError,
        "^efc_seed must be",
    ),
    (
        "objective momentum of three names momentum",
        lambda: LongTailObjective(nn.Linear(4, 8), 8, 32, momentum=(0.9, 0.99, 1.0)),
        ValueError,
        "^momentum must be a sequence of 2 numbers",
    ),
    (
        "objective attributes (N, 2) names attributes",
        lambda: objective()(torch.randn(4, 8), torch.arange(4), attributes=torch.zeros(4, 2)),
        ValueError,
        "^attributes must be",
    ),
    (
        "objective integer view",
        lambda: objective()(torch.randn(4, 8), torch.arange(4), view=torch.zeros(4, 8).long()),
        TypeError,
        "^view must be a floating tensor",
    ),
    (
        "state_category thresholds dict",
        lambda: state_category(trajectories(), 0.5, thresholds={"min_speed": 1.0}),  # type: ignore[arg-type]
        TypeError,
        r"^thresholds must be a CategoryThresholds, got dict \(for some values changed",
    ),
    (
        "format_table precision -1",
        lambda: metrics.format_table({"A": {"All": {"minADE": 1.0, "minFDE": 2.0}}}, precision=-1),
        ValueError,
        "^precision must be an integer >= 0, got -1",
    ),
    (
        "objective NaN view",
        lambda: objective()(torch.randn(4, 8), torch.arange(4), view=torch.full((4, 8), NAN)),
        ValueError,
        "^view contains NaN",
    ),
]


@pytest.mark.parametrize(("call", "error", "match"), [case[1:] for case in REFUSED],
                         ids=[case[0] for case in REFUSED])  # fmt: skip
def test_bad_input_raises_one_clear_error_naming_the_argument(
    call: Callable[[], object], error: type[Exception], match: str
) -> None:
    with pytest.raises(error, match=match):
        call()


def test_numpy_integers_are_accepted_where_ints_are() -> None:
    assert AttributeHeads(np.int64(32), num_heads=np.int64(4)).dim == 32
    assert AttributeNormalizer(np.int32(3)).num_attributes == 3
    ids = agent_indices(torch.tensor([0, 1]), torch.tensor([2, 3]), np.int64(5))
    assert ids.tolist() == [10, 15]


def test_min_fde_and_miss_rate_without_future_steps_are_zero_like_min_ade() -> None:
    pred, truth = torch.zeros(3, 2, 0, 2), torch.zeros(3, 0, 2)
    for metric in (metrics.min_ade, metrics.min_fde, metrics.miss_rate):
        assert metric(pred, truth).tolist() == [0.0, 0.0, 0.0], metric.__name__


# ------------------------------------------------------------------------------- meta tensors


def meta(*shape: int) -> torch.Tensor:
    return torch.zeros(shape, device="meta")


META_ENTRY_POINTS: dict[str, Callable[[], object]] = {
    "AMCLLoss": lambda: AMCLLoss(8)(meta(4, 8), meta(4, 8)),
    "FDCLLoss": lambda: FDCLLoss()(meta(4, 2, 8), torch.zeros(4, dtype=torch.long)),
    "EFC.update": lambda: EvolvingFeatureClustering(8, 8).update(meta(4, 8), torch.arange(4)),
    "EFC.labels": lambda: EvolvingFeatureClustering(8, 8).labels(
        torch.zeros(4, dtype=torch.long, device="meta")
    ),
    "AttributeHeads": lambda: AttributeHeads(8, num_heads=2)(meta(4, 3, 8)),
    "attribute_loss": lambda: attribute_loss(meta(4, 3), meta(4, 3)),
    "objective": lambda: objective()(meta(4, 8), torch.arange(4)),
    "AttributeNormalizer.fit": lambda: AttributeNormalizer().fit(meta(4, 3)),
    "augmenter": lambda: AttributeGuidedAugmenter()(meta(4, 5, 2), None, meta(4, 3)),
    "shift": lambda: shift(meta(4, 5, 2), None, 1.0),
    "prediction_error": lambda: prediction_error(meta(4, 2, 5, 2), meta(4, 5, 2)),
    "collision_risk": lambda: collision_risk(meta(4, 5, 2), meta(4, 1, 5, 2), 0.5),
    "state_complexity": lambda: state_complexity(meta(4, 5, 2), 0.5),
    "tail_mask": lambda: tail_mask(meta(10), 10),
    "min_ade": lambda: metrics.min_ade(meta(4, 2, 5, 2), meta(4, 5, 2)),
    "agent_indices": lambda: agent_indices(
        torch.zeros(3, dtype=torch.long, device="meta"), torch.tensor([0]), 4
    ),
    "CosineMomentumSchedule": lambda: CosineMomentumSchedule(base=meta()),
    "CosineMomentumSchedule(progress)": lambda: CosineMomentumSchedule()(meta()),
    "sampler labels_fn": lambda: list(
        PseudoLabelBalancedSampler(lambda: torch.zeros(3, dtype=torch.long, device="meta"), 3)
    ),
}


@pytest.mark.parametrize("call", META_ENTRY_POINTS.values(), ids=META_ENTRY_POINTS.keys())
def test_a_meta_tensor_gets_the_one_clear_error(call: Callable[[], object]) -> None:
    with pytest.raises(ValueError, match="is a meta tensor"):
        call()


# ------------------------------------------------------------- finite input, non-finite result

OVERFLOWING: dict[str, Callable[[], object]] = {
    "shift(magnitude=1e39)": lambda: shift(trajectories(), None, 1e39),
    "float16 shift at 1e5": lambda: shift(trajectories(value=6e4).half(), None, 1e5),
    "prediction_error at 1e20": lambda: prediction_error(
        trajectories(value=1e20).unsqueeze(1), trajectories(value=-1e20)
    ),
    "collision_risk at 1e19": lambda: collision_risk(
        torch.linspace(-1e19, 1e19, 20).view(2, 5, 2),
        torch.linspace(1e19, -1e19, 20).view(2, 1, 5, 2),
        0.5,
    ),
    "state_complexity(dt=1e-15)": lambda: state_complexity(
        torch.randn(2, 6, 2, generator=torch.Generator().manual_seed(0)), 1e-15
    ),
    "min_ade at 1e20": lambda: metrics.min_ade(
        trajectories(value=1e20).unsqueeze(1), trajectories(value=-1e20)
    ),
    "inverse_transform(1e3)": lambda: (
        AttributeNormalizer().fit(torch.rand(10, 3)).inverse_transform(torch.full((2, 3), 1e3))
    ),
    "attribute_loss(values=1e20)": lambda: attribute_loss(
        torch.full((2, 3), 1e20), torch.zeros(2, 3)
    ),
}


@pytest.mark.parametrize("call", OVERFLOWING.values(), ids=OVERFLOWING.keys())
def test_finite_input_gives_a_finite_result_or_a_clear_error(call: Callable[[], object]) -> None:
    try:
        result = call()
    except ValueError as error:
        assert "overflow" in str(error) or "beyond" in str(error), error
        return
    values = result if isinstance(result, tuple) else (result,)
    for value in values:
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            assert bool(torch.isfinite(value).all())


def test_extreme_float32_positions_that_fit_still_give_values() -> None:
    """The overflow errors are not a range limit: coordinates of 1e17 m compute as usual."""
    far = trajectories(value=1e17)
    error = prediction_error((2 * far).unsqueeze(1), far)
    torch.testing.assert_close(error, torch.full((2,), math.sqrt(2) * 1e17))
    assert torch.isfinite(collision_risk(far, far.unsqueeze(1) + 5.0, 0.5)).all()


# --------------------------------------------------------------------------- scale invariance


@pytest.mark.parametrize("exponent", [-120, -60, -40, -20, 0, 20, 40, 60, 120])
def test_the_losses_are_scale_invariant_over_the_whole_float32_range(exponent: int) -> None:
    """AMCL and FDCL compare directions: a factor 2^e leaves them (values and gradients) as
    they are for every e whose embeddings are finite normal float32 numbers."""
    generator = torch.Generator().manual_seed(0)
    query = torch.randn(16, 8, generator=generator)
    key = query + 0.3 * torch.randn(16, 8, generator=generator)
    labels = torch.randint(0, 3, (16,), generator=generator)
    scale = 2.0**exponent

    def losses(factor: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q = (query * factor).requires_grad_()
        amcl = AMCLLoss(8, queue_size=32, num_negatives=8).eval()(q, key * factor)
        fdcl = FDCLLoss()(torch.stack([q, key * factor], 1), labels)
        (amcl + fdcl).backward()
        assert q.grad is not None
        return amcl.detach(), fdcl.detach(), q.grad * factor  # d/dq scales as 1/factor

    for got, expected in zip(losses(scale), losses(1.0), strict=True):
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
