"""Every argument of every public callable, broken in every way its kind allows, raises a
``ValueError`` or ``TypeError`` whose message names that argument.

Each entry gives a callable, a builder of valid arguments and the kind of each argument; the
sweep replaces one argument at a time with each bad value of its kind. An error of another type
(an ``IndexError`` from deep inside, an ``AttributeError`` on a list), an error that does not name
the argument, or a call that returns, fails the case.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
import torch
from torch import Tensor, nn

from longtail_contrast import (
    AgentIndexMap,
    AMCLLoss,
    AttributeGuidedAugmenter,
    AttributeHeads,
    CosineMomentumSchedule,
    EvolvingFeatureClustering,
    FDCLLoss,
    LongTailObjective,
    MomentumEncoder,
    NegativeQueue,
    PseudoLabelBalancedSampler,
    agent_indices,
    attribute_loss,
    metrics,
)
from longtail_contrast.attributes import (
    AttributeNormalizer,
    CategoryThresholds,
    collision_risk,
    constant_velocity,
    flat_attributes,
    prediction_error,
    state_category,
    state_complexity,
    tail_mask,
    tail_subsets,
)
from longtail_contrast.augment import random_mask, shift, simplify, subset

N, T, D = 6, 5, 4


def nan_entry(x: Tensor) -> Tensor:
    broken = x.clone()
    broken.view(-1)[-1] = math.nan
    return broken


def inf_entry(x: Tensor) -> Tensor:
    broken = x.clone()
    broken.view(-1)[0] = math.inf
    return broken


def negative_entry(x: Tensor) -> Tensor:
    broken = x.clone()
    broken[0] = -5
    return broken


# the bad values of each kind of argument: (label, value from the valid one)
BAD: dict[str, list[tuple[str, Callable[[Any], Any]]]] = {
    "float tensor": [
        ("NaN", nan_entry),
        ("inf", inf_entry),
        ("integer", lambda x: x.long()),
        ("meta", lambda x: x.to("meta")),
        ("list", lambda x: x.tolist()),
        ("extra dimension", lambda x: x.unsqueeze(0)),
    ],
    "index tensor": [
        ("floating", lambda x: x.float()),
        ("bool", lambda x: x.bool()),
        ("meta", lambda x: x.to("meta")),
        ("list", lambda x: x.tolist()),
        ("extra dimension", lambda x: x.unsqueeze(0)),
        ("below -1", negative_entry),
    ],
    "mask": [
        ("integer", lambda x: x.long()),
        ("row too few", lambda x: x[:-1]),
        ("list", lambda x: x.tolist()),
    ],
    "count": [
        ("NaN", lambda _: math.nan),
        ("fraction", lambda _: 1.5),
        ("string", lambda _: "3"),
        ("bool", lambda _: True),
        ("negative", lambda _: -1),
        ("None", lambda _: None),
    ],
    "positive real": [
        ("NaN", lambda _: math.nan),
        ("inf", lambda _: math.inf),
        ("negative", lambda _: -1.0),
        ("string", lambda _: "x"),
        ("None", lambda _: None),
    ],
    "real": [("NaN", lambda _: math.nan), ("string", lambda _: "x"), ("None", lambda _: None)],
    "choice": [("unknown", lambda _: "no such option"), ("None", lambda _: None)],
}


def randn(*shape: int) -> Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(sum(shape)))


def walk() -> Tensor:
    return randn(N, T, 2).cumsum(1)


def ones(*shape: int) -> Tensor:
    return torch.ones(*shape, dtype=torch.bool)


def fitted_normaliser() -> AttributeNormalizer:
    return AttributeNormalizer().fit(randn(20, 3).abs())


def view() -> Any:
    augmenter = AttributeGuidedAugmenter()
    return augmenter, augmenter(walk(), None, randn(N, 3))


def clustered() -> EvolvingFeatureClustering:
    efc = EvolvingFeatureClustering(N, D, num_clusters=2, warmup_epochs=0, backend="torch")
    efc.update(randn(N, D), torch.arange(N))
    return efc


# name: (call taking the arguments by keyword, valid arguments, kind of each swept argument)
Entry = tuple[Callable[..., object], Callable[[], dict[str, Any]], dict[str, str]]
ENTRIES: dict[str, Entry] = {
    "AMCLLoss": (
        lambda **a: AMCLLoss(**a),
        lambda: {"dim": D, "queue_size": 8, "num_negatives": 2, "temperature": 0.1},
        {"dim": "count", "queue_size": "count", "num_negatives": "count",
         "temperature": "positive real"},
    ),
    "AMCLLoss.forward": (
        lambda query, key, **a: AMCLLoss(D, queue_size=8, num_negatives=2)(query, key, **a),
        lambda: {"query": randn(N, D), "key": randn(N, D), "indices": torch.arange(N),
                 "valid": ones(N)},
        {"query": "float tensor", "key": "float tensor", "indices": "index tensor",
         "valid": "mask"},
    ),
    "FDCLLoss": (
        lambda **a: FDCLLoss(**a),
        lambda: {"temperature": 0.1, "focusing": 1.0, "reduction": "mean"},
        {"temperature": "positive real", "focusing": "positive real", "reduction": "choice"},
    ),
    "FDCLLoss.forward": (
        lambda features, labels, **a: FDCLLoss()(features, labels, **a),
        lambda: {"features": randn(N, 2, D), "labels": torch.arange(N) % 2, "valid": ones(N)},
        {"features": "float tensor", "labels": "index tensor", "valid": "mask"},
    ),
    "NegativeQueue.enqueue": (
        lambda keys, indices: NegativeQueue(8, D).enqueue(keys, indices),
        lambda: {"keys": randn(N, D), "indices": torch.arange(N)},
        {"keys": "float tensor", "indices": "index tensor"},
    ),
    "CosineMomentumSchedule": (
        lambda progress, **a: CosineMomentumSchedule(**a)(progress),
        lambda: {"base": 0.9, "final": 0.99, "total": 10.0, "progress": 1.0},
        {"base": "real", "final": "real", "total": "positive real", "progress": "real"},
    ),
    "MomentumEncoder.update": (
        lambda progress: MomentumEncoder(nn.Linear(2, 2), CosineMomentumSchedule()).update(
            progress
        ),
        lambda: {"progress": 1.0},
        {"progress": "real"},
    ),
    "EvolvingFeatureClustering": (
        lambda **a: EvolvingFeatureClustering(**a),
        lambda: {"num_samples": N, "dim": D, "num_clusters": 2, "warmup_epochs": 0,
                 "niter": 5, "n_init": 1, "seed": 0, "recluster_every": 2, "backend": "torch"},
        {"num_samples": "count", "dim": "count", "num_clusters": "count", "niter": "count",
         "n_init": "count", "seed": "count", "warmup_epochs": "count", "backend": "choice"},
    ),
    "EvolvingFeatureClustering.update": (
        lambda features, indices: EvolvingFeatureClustering(N, D).update(features, indices),
        lambda: {"features": randn(N, D), "indices": torch.arange(N)},
        {"features": "float tensor", "indices": "index tensor"},
    ),
    "EvolvingFeatureClustering.step": (
        lambda epoch: clustered().recluster_if_due(epoch), lambda: {"epoch": 0}, {"epoch": "count"},
    ),
    "EvolvingFeatureClustering.labels": (
        lambda indices: clustered().labels(indices),
        lambda: {"indices": torch.arange(N)},
        {"indices": "index tensor"},
    ),
    "PseudoLabelBalancedSampler": (
        lambda **a: PseudoLabelBalancedSampler(lambda: torch.zeros(N, dtype=torch.long), **a),
        lambda: {"num_samples": N, "num_draws": 4, "seed": 0},
        {"num_samples": "count", "num_draws": "count", "seed": "count"},
    ),
    "PseudoLabelBalancedSampler.set_epoch": (
        lambda epoch: PseudoLabelBalancedSampler(lambda: torch.zeros(N), N).set_epoch(epoch),
        lambda: {"epoch": 1},
        {"epoch": "count"},
    ),
    "AttributeHeads": (
        lambda **a: AttributeHeads(**a),
        lambda: {"dim": 8, "num_heads": 2},
        {"dim": "count", "num_heads": "count"},
    ),
    "AttributeHeads.forward": (
        lambda context, valid: AttributeHeads(D, num_heads=2)(context, valid=valid),
        lambda: {"context": randn(N, 3, D), "valid": ones(N, 3)},
        {"context": "float tensor", "valid": "mask"},
    ),
    "attribute_loss": (
        attribute_loss,
        lambda: {"values": randn(N, 3), "targets": randn(N, 3), "valid": ones(N),
                 "reduction": "mean"},
        {"values": "float tensor", "targets": "float tensor", "valid": "mask",
         "reduction": "choice"},
    ),
    "LongTailObjective": (
        lambda **a: LongTailObjective(nn.Linear(3, D), **a),
        lambda: {"dim": D, "num_samples": N, "epochs": 10.0, "queue_size": 8,
                 "num_negatives": 2, "num_clusters": 2, "efc_seed": 0, "projection_dim": 8,
                 "reduction": "mean", "fdcl_view": "online", "efc_backend": "torch"},
        {"dim": "count", "num_samples": "count", "epochs": "positive real",
         "queue_size": "count", "num_negatives": "count", "num_clusters": "count",
         "efc_seed": "count", "projection_dim": "count", "reduction": "choice",
         "fdcl_view": "choice", "efc_backend": "choice"},
    ),
    "LongTailObjective.forward": (
        lambda embedding, indices, **a: LongTailObjective(
            nn.Linear(3, D), D, N, queue_size=8, num_negatives=2
        )(embedding, indices, **a),
        lambda: {"embedding": randn(N, D), "indices": torch.arange(N), "key": randn(N, D),
                 "view": randn(N, D), "attributes": randn(N, 3), "valid": ones(N)},
        {"embedding": "float tensor", "indices": "index tensor", "key": "float tensor",
         "view": "float tensor", "attributes": "float tensor", "valid": "mask"},
    ),
    "agent_indices": (
        agent_indices,
        lambda: {"batch": torch.tensor([0, 0, 1]), "scene_indices": torch.tensor([3, 1]),
                 "max_agents": 4, "valid": ones(3)},
        {"batch": "index tensor", "scene_indices": "index tensor", "max_agents": "count",
         "valid": "mask"},
    ),
    "AgentIndexMap.forward": (
        lambda **a: AgentIndexMap([2, 2, 2, 2])(**a),
        lambda: {"batch": torch.tensor([0, 0, 1]), "scene_indices": torch.tensor([3, 1]),
                 "valid": ones(3)},
        {"batch": "index tensor", "scene_indices": "index tensor", "valid": "mask"},
    ),
    "AttributeGuidedAugmenter.forward": (
        lambda traj, valid, attributes: AttributeGuidedAugmenter()(traj, valid, attributes),
        lambda: {"traj": walk(), "valid": ones(N, T), "attributes": randn(N, 3)},
        {"traj": "float tensor", "valid": "mask", "attributes": "float tensor"},
    ),
    "AttributeGuidedAugmenter.policy_loss": (
        lambda **a: (lambda pair: pair[0].policy_loss(pair[1], **a))(view()),
        lambda: {"reward": randn(N), "entropy_weight": 0.01, "valid": ones(N)},
        {"reward": "float tensor", "entropy_weight": "positive real", "valid": "mask"},
    ),
    "shift": (
        shift,
        lambda: {"traj": walk(), "valid": ones(N, T), "magnitude": 1.0},
        {"traj": "float tensor", "valid": "mask", "magnitude": "positive real"},
    ),
    "random_mask": (
        random_mask,
        lambda: {"traj": walk(), "valid": ones(N, T), "keep_prob": 0.5},
        {"traj": "float tensor", "valid": "mask", "keep_prob": "positive real"},
    ),
    "simplify": (
        simplify,
        lambda: {"traj": walk(), "valid": ones(N, T), "epsilon": 0.1, "fill": "drop"},
        {"traj": "float tensor", "valid": "mask", "epsilon": "positive real", "fill": "choice"},
    ),
    "subset": (
        subset,
        lambda: {"traj": walk(), "valid": ones(N, T), "ratio": 0.5, "anchor": "random"},
        {"traj": "float tensor", "valid": "mask", "ratio": "positive real", "anchor": "choice"},
    ),
    "prediction_error": (
        prediction_error,
        lambda: {"pred": randn(N, 2, T, 2), "gt": randn(N, T, 2), "valid": ones(N, T)},
        {"pred": "float tensor", "gt": "float tensor", "valid": "mask"},
    ),
    "collision_risk": (
        collision_risk,
        lambda: {"target_pos": walk(), "others_pos": randn(N, 2, T, 2), "dt": 0.5,
                 "target_valid": ones(N, T), "contact_distance": 0.5},
        {"target_pos": "float tensor", "others_pos": "float tensor", "dt": "positive real",
         "target_valid": "mask", "contact_distance": "positive real"},
    ),
    "state_complexity": (
        state_complexity,
        lambda: {"pos": walk(), "dt": 0.5, "valid": ones(N, T), "alpha": 1.0,
                 "min_speed": 0.5},
        {"pos": "float tensor", "dt": "positive real", "valid": "mask", "alpha": "real",
         "min_speed": "positive real"},
    ),
    "state_category": (
        state_category,
        lambda: {"pos": walk(), "dt": 0.5, "valid": ones(N, T)},
        {"pos": "float tensor", "dt": "positive real", "valid": "mask"},
    ),
    "CategoryThresholds": (
        lambda **a: CategoryThresholds(**a),
        lambda: {"max_deceleration": 3.0, "min_speed": 0.5},
        {"max_deceleration": "positive real", "min_speed": "positive real"},
    ),
    "tail_mask": (
        tail_mask,
        lambda: {"values": randn(N), "top_percent": 10.0, "valid": ones(N)},
        {"values": "float tensor", "top_percent": "positive real", "valid": "mask"},
    ),
    "tail_subsets": (
        tail_subsets,
        lambda: {"values": randn(N), "valid": ones(N)},
        {"values": "float tensor", "valid": "mask"},
    ),
    "AttributeNormalizer": (
        lambda **a: AttributeNormalizer(**a),
        lambda: {"num_attributes": 3, "method": "quantile"},
        {"num_attributes": "count", "method": "choice"},
    ),
    "AttributeNormalizer.fit": (
        lambda **a: AttributeNormalizer().fit(**a),
        lambda: {"values": randn(N, 3).abs(), "valid": ones(N)},
        {"values": "float tensor", "valid": "mask"},
    ),
    "AttributeNormalizer.transform": (
        lambda values: fitted_normaliser().transform(values),
        lambda: {"values": randn(N, 3)},
        {"values": "float tensor"},
    ),
    "AttributeNormalizer.inverse_transform": (
        lambda normalized: fitted_normaliser().inverse_transform(normalized),
        lambda: {"normalized": randn(N, 3)},
        {"normalized": "float tensor"},
    ),
    "constant_velocity": (
        constant_velocity,
        lambda: {"history": walk(), "future_steps": 3, "history_valid": ones(N, T)},
        {"history": "float tensor", "future_steps": "count", "history_valid": "mask"},
    ),
    "flat_attributes": (
        flat_attributes,
        lambda: {"positions": walk(), "valid": ones(N, T), "batch": torch.arange(N) // 3,
                 "history_steps": 2, "dt": 0.5},
        {"positions": "float tensor", "valid": "mask", "batch": "index tensor",
         "history_steps": "count", "dt": "positive real"},
    ),
    "min_ade": (
        metrics.min_ade,
        lambda: {"pred": randn(N, 3, T, 2), "gt": randn(N, T, 2), "valid": ones(N, T),
                 "probs": randn(N, 3).softmax(1), "k": 2},
        {"pred": "float tensor", "gt": "float tensor", "valid": "mask",
         "probs": "float tensor", "k": "count"},
    ),
    "miss_rate": (
        metrics.miss_rate,
        lambda: {"pred": randn(N, 3, T, 2), "gt": randn(N, T, 2), "threshold": 2.0,
                 "criterion": "final"},
        {"pred": "float tensor", "gt": "float tensor", "threshold": "positive real",
         "criterion": "choice"},
    ),
    "long_tail_table": (
        metrics.long_tail_table,
        lambda: {"metrics": {"minFDE": randn(N)}, "rank_by": randn(N), "valid": ones(N)},
        {"rank_by": "float tensor", "valid": "mask"},
    ),
    "category_table": (
        metrics.category_table,
        lambda: {"metrics": {"minFDE": randn(N)}, "categories": torch.arange(N) % 5,
                 "valid": ones(N)},
        {"categories": "index tensor", "valid": "mask"},
    ),
}  # fmt: skip

# (entry, argument, bad value) whose outcome is legitimately not an error
DEFINED = {
    ("CosineMomentumSchedule", "progress", "negative"),  # progress is clamped to [0, total]
    ("LongTailObjective.forward", "indices", "below -1"),  # ids of valid agents only are read
    ("PseudoLabelBalancedSampler", "num_draws", "None"),  # one draw per sample
    ("min_ade", "k", "None"),  # every mode
    ("LongTailObjective", "projection_dim", "None"),  # no projection head
}

CASES = [
    pytest.param(entry, argument, label, bad, id=f"{entry}-{argument}-{label}")
    for entry, (_, _, kinds) in ENTRIES.items()
    for argument, kind in kinds.items()
    for label, bad in BAD[kind]
    if (entry, argument, label) not in DEFINED
]


def names_in_message(argument: str) -> tuple[str, ...]:
    """The argument's name, as the message names it (``rank_by`` is ranked as ``values``)."""
    aliases = {"rank_by": ("rank_by", "values")}
    return aliases.get(argument, (argument,))


@pytest.mark.parametrize(("entry", "argument", "label", "bad"), CASES)
def test_each_bad_argument_raises_an_error_that_names_it(
    entry: str, argument: str, label: str, bad: Callable[[Any], Any]
) -> None:
    call, valid_arguments, _ = ENTRIES[entry]
    arguments = valid_arguments()
    call(**arguments)  # the unbroken call is valid
    arguments = valid_arguments()
    arguments[argument] = bad(arguments[argument])
    with pytest.raises((ValueError, TypeError)) as raised:
        call(**arguments)
    message = str(raised.value)
    assert any(name in message for name in names_in_message(argument)), message
