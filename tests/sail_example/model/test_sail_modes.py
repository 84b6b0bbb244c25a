"""The mode probabilities learn which mode is right: the classification is trained on what
evaluation reads, and nothing else in the SAIL step can fight it."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from examples.sail.data.prepared import Prepared, prepare
from examples.sail.data.samples import AgentSamples
from examples.sail.data.scenes import SceneBatch, Scenes
from examples.sail.model.errors import predict
from examples.sail.model.losses import best_mode, task_loss
from examples.sail.model.predictor import SAILConfig, SAILPredictor
from examples.sail.training.config import PARTS, TrainConfig
from examples.sail.training.trainer import Trainer

pytestmark = pytest.mark.slow

HISTORY, FUTURE = 8, 12


def fork(n: int, seed: int) -> AgentSamples:
    """Agents driving along +x whose future bends left or right by 21 m; the side is visible
    in the history, which approaches the x axis from that side."""
    generator = torch.Generator().manual_seed(seed)
    side = (torch.randint(0, 2, (n, 1), generator=generator) * 2 - 1).float()
    speed = 1.0 + torch.rand(n, 1, generator=generator)
    past = torch.arange(-HISTORY + 1, 1).float()
    ahead = torch.arange(1, FUTURE + 1).float()
    history = torch.stack([speed * past, 0.3 * side * (past / past[0]) ** 2], dim=-1)
    future = torch.stack([speed * ahead, 0.15 * side * ahead**2], dim=-1)
    history = history + 0.02 * torch.randn(history.shape, generator=generator)
    future = future + 0.02 * torch.randn(future.shape, generator=generator)
    history = history - history[:, -1:]  # the current position is the origin
    return AgentSamples(
        history=history,
        history_valid=torch.ones(n, HISTORY, dtype=torch.bool),
        future=future,
        future_valid=torch.ones(n, FUTURE, dtype=torch.bool),
        neighbours=torch.zeros(n, 0, HISTORY + FUTURE, 2),
        neighbours_valid=torch.zeros(n, 0, HISTORY + FUTURE, dtype=torch.bool),
        origin=torch.zeros(n, 2),
        heading=torch.zeros(n),
        dt=0.4,
        tokens=tuple(f"agent{seed}_{i}" for i in range(n)),
    )


def ranking(model: SAILPredictor, data: Prepared) -> tuple[float, float, float]:
    """Cross-entropy at the best mode, share of samples whose best mode is the most probable,
    and the best mode's mean FDE."""
    positions, probs = predict(model, data)
    samples = data.samples
    best = best_mode(positions, samples.future, samples.future_valid)
    rows = torch.arange(len(best))
    cross_entropy = -probs[rows, best].clamp(min=1e-12).log().mean()
    first = (probs.argmax(dim=1) == best).float().mean()
    fde = (positions[rows, best, -1] - samples.future[:, -1]).norm(dim=-1).mean()
    return float(cross_entropy), float(first), float(fde)


@pytest.mark.parametrize("sail", [False, True], ids=["plain", "full-sail"])
def test_the_mode_visible_in_the_history_is_ranked_first(sail: bool) -> None:
    """Plain predictor and the full SAIL step (AGTA views, AMCL, EFC, FDCL, attribute heads):
    both must learn the fork, i.e. a validation cross-entropy near 0 at the best mode."""
    config = TrainConfig(
        epochs=5, batch_size=32, lr=2e-3, warmup_epochs=1, recluster_every=1, num_clusters=2,
        queue_size=128, num_negatives=16, max_simplify=0.2, max_shift=0.3,
        model=SAILConfig(num_modes=3, use_attribute_heads=sail),
        **{part: sail for part in PARTS},
    )  # fmt: skip
    trainer = Trainer(config, prepare(fork(512, seed=0)))
    for _ in range(config.epochs):
        trainer.train_epoch()
    cross_entropy, first, fde = ranking(trainer.model, prepare(fork(256, seed=1)))
    assert fde < 3.0  # the modes cover both branches (they are 42 m apart at the end)
    assert first > 0.95
    assert cross_entropy < 0.15 * math.log(3)


def _batch(n: int = 4) -> SceneBatch:
    samples = replace(
        fork(n, seed=2),
        neighbours=torch.randn(n, 3, HISTORY + FUTURE, 2),
        neighbours_valid=torch.ones(n, 3, HISTORY + FUTURE, dtype=torch.bool),
    )
    return Scenes.from_samples(samples).batch()


def test_the_classification_trains_the_mode_scorer_only() -> None:
    model = SAILPredictor(SAILConfig(num_modes=4))
    out = model(_batch())
    task_loss(out, fork(4, seed=2).future)["cls"].backward()
    scorer = {id(p) for p in model.mode_scorer.parameters()}
    for name, parameter in model.named_parameters():
        touched = parameter.grad is not None and bool(parameter.grad.abs().sum() > 0)
        # the last bias of the scorer shifts every logit alike: softmax gives it no gradient
        if id(parameter) in scorer and name != "mode_scorer.score.6.bias":
            assert touched, name
        elif id(parameter) not in scorer:
            assert not touched, name


def test_mode_inputs_give_the_logits_of_the_forward_pass() -> None:
    model = SAILPredictor(SAILConfig(num_modes=4)).eval()
    batch = _batch()
    inputs = model.mode_inputs(batch)
    assert not any(part.requires_grad for part in inputs)
    assert inputs.loc.shape == (4, 4, FUTURE, 2) and inputs.modes.shape == (4, 4, 32)
    torch.testing.assert_close(model.mode_scorer(inputs), model(batch).logits)


def test_the_refit_changes_the_mode_scorer_only_and_lowers_its_loss() -> None:
    config = TrainConfig(
        epochs=1, batch_size=32, lr=2e-3, mode_refit_epochs=0, model=SAILConfig(num_modes=3),
        **{part: False for part in PARTS},
    )  # fmt: skip
    trainer = Trainer(config, prepare(fork(256, seed=0)))
    trainer.train_epoch()
    inputs, best = trainer._mode_targets()
    scorer = trainer.model.mode_scorer
    with torch.no_grad():
        before_loss = float(torch.nn.functional.cross_entropy(scorer(inputs), best))
    before = {name: p.detach().clone() for name, p in trainer.model.named_parameters()}
    trainer.config.mode_refit_epochs = 4
    last = trainer.refit_mode_scorer()
    with torch.no_grad():
        after_loss = float(torch.nn.functional.cross_entropy(scorer(inputs), best))
    assert after_loss < before_loss and math.isfinite(last)
    for name, parameter in trainer.model.named_parameters():
        same = torch.equal(parameter.detach(), before[name])
        assert same != name.startswith("mode_scorer."), name


def test_the_last_epoch_refits_the_mode_scorer_and_logs_it() -> None:
    config = TrainConfig(
        epochs=2, batch_size=64, mode_refit_epochs=2, model=SAILConfig(num_modes=3),
        **{part: False for part in PARTS},
    )  # fmt: skip
    trainer = Trainer(config, prepare(fork(128, seed=0)))
    assert "cls_refit" not in trainer.train_epoch()
    assert "cls_refit" in trainer.train_epoch()
    assert "cls_refit" in trainer.log[-1]


def test_a_refit_without_a_valid_future_changes_nothing() -> None:
    samples = fork(64, seed=0)
    samples = AgentSamples(
        **{**vars(samples), "future_valid": torch.zeros(64, FUTURE, dtype=torch.bool)}
    )
    config = TrainConfig(epochs=1, model=SAILConfig(num_modes=3), **{p: False for p in PARTS})
    trainer = Trainer(config, prepare(samples))
    trainer.model.eval()
    before = {name: p.detach().clone() for name, p in trainer.model.named_parameters()}
    assert math.isnan(trainer.refit_mode_scorer(3))
    assert not trainer.model.training
    assert all(torch.equal(p, before[n]) for n, p in trainer.model.named_parameters())
    with pytest.raises(ValueError, match="epochs must be an integer >= 0, got -1"):
        trainer.refit_mode_scorer(-1)


def test_best_mode_is_the_lowest_ade_over_the_valid_steps() -> None:
    generator = torch.Generator().manual_seed(3)
    loc = torch.randn(6, 5, FUTURE, 2, generator=generator, dtype=torch.float64)
    future = torch.randn(6, FUTURE, 2, generator=generator, dtype=torch.float64)
    valid = torch.rand(6, FUTURE, generator=generator) > 0.3
    valid[0] = False  # no valid step: mode 0
    expected = []
    for i in range(6):
        steps = [t for t in range(FUTURE) if valid[i, t]]
        ades = [
            sum(float((loc[i, k, t] - future[i, t]).norm()) for t in steps) / max(len(steps), 1)
            for k in range(5)
        ]
        expected.append(min(range(5), key=ades.__getitem__) if steps else 0)
    assert best_mode(loc, future, valid).tolist() == expected
