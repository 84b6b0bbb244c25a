"""The training loop of the SAIL predictor: `Trainer` holds a run's whole state (`state_dict`)
and trains it epoch by epoch with the library's `LongTailObjective`; `train` runs it to the
configured epochs with a checkpoint after each. The command is `training.cli`."""

from __future__ import annotations

import math
import random
from dataclasses import asdict
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from longtail_contrast import AttributeGuidedAugmenter, LongTailObjective
from longtail_contrast.attributes import AttributeNormalizer

from ..data.prepared import Prepared
from ..data.scenes import SceneBatch
from ..data.sources import SourceConfig
from ..model.losses import best_mode, task_loss
from ..model.predictor import SAILPredictor
from ..model.scorer import ModeInputs
from .checkpoints import CHECKPOINT, load_checkpoint, save_checkpoint
from .config import TrainConfig

_INFERENCE_BATCH = 256  # targets per forward pass without gradients


class Batch(NamedTuple):
    """One training batch: the predictor's input and what the losses read."""

    indices: Tensor  # (B,) the samples
    scene: SceneBatch
    future: Tensor  # (B, T_f, 2)
    future_valid: Tensor  # (B, T_f)
    attributes: Tensor  # (B, 3) raw


class _Batches(Dataset):
    """Index batches → `Batch` es, so that DataLoader workers can assemble them."""

    def __init__(self, data: Prepared) -> None:
        self.data = data

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, indices: Tensor) -> Batch:
        data = self.data
        return Batch(
            indices,
            data.scenes.batch(indices),
            data.samples.future[indices],
            data.samples.future_valid[indices],
            data.attributes.values[indices],
        )


class _Embedder(nn.Module):
    """`SAILPredictor.embed` as a module's forward: what `LongTailObjective` keeps a momentum
    copy of (the copy holds the whole predictor; only its embedding is ever read)."""

    def __init__(self, model: SAILPredictor) -> None:
        super().__init__()
        self.model = model

    def forward(self, *inputs: Any) -> Tensor:
        return self.model.embed(*inputs)


class Trainer:
    """The training state of one run; `state_dict` holds all of it."""

    def __init__(
        self,
        config: TrainConfig,
        train: Prepared,
        *,
        source: SourceConfig | None = None,
        name: str | None = None,
    ) -> None:
        if config.fdcl_view == "key" and not (config.amcl and config.fdcl):
            raise ValueError("fdcl_view='key' is FDCL on AMCL's momentum key: it needs both on")
        self.config = config
        self.train = train
        # where the samples came from and the run's name: what evaluation reads back
        self.source, self.name = source, name
        torch.manual_seed(config.seed)
        random.seed(config.seed)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.model = SAILPredictor(config.model)
        self.augmenter = AttributeGuidedAugmenter(
            max_simplify=config.max_simplify, max_shift=config.max_shift
        )
        heads = self.model.attribute_heads
        self.objective = LongTailObjective(
            _Embedder(self.model),
            config.model.dim,
            len(train),
            lambdas=config.lambdas,
            epochs=config.epochs,
            momentum=config.momentum,
            num_clusters=config.num_clusters,
            warmup_epochs=config.warmup_epochs,
            recluster_every=config.recluster_every if config.efc else None,
            queue_size=config.queue_size,
            num_negatives=config.num_negatives,
            attribute_heads=heads if heads is not None else False,  # the decoder reads them
            efc_seed=config.seed,
            efc_normalize=config.efc_normalize,
            fdcl_during_warmup=config.fdcl_during_warmup,
            fdcl_view=config.fdcl_view,
            projection_dim=config.projection_dim,
        )
        parameters = list(self.model.parameters()) + list(self.augmenter.parameters())
        known = {id(parameter) for parameter in parameters}
        parameters += [  # the objective's own (a projection head), not the shared heads
            p for p in self.objective.parameters() if p.requires_grad and id(p) not in known
        ]
        self.optimizer = torch.optim.Adam(parameters, lr=config.lr, fused=True)
        self.normalizer = AttributeNormalizer().fit(train.attributes.values)
        self.epoch = 0
        self.log: list[dict[str, float]] = []

    def state_dict(self) -> dict[str, Any]:
        return {
            "config": asdict(self.config),
            "epoch": self.epoch,
            "log": self.log,
            "model": self.model.state_dict(),
            "objective": self.objective.state_dict(),
            "augmenter": self.augmenter.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
            "python_rng": random.getstate(),
            "efc_stability": self.efc_stability(),  # derived: for the report, not resumed
            "source": None if self.source is None else self.source.to_dict(),
            "name": self.name,
        }

    def efc_stability(self) -> list[tuple[int, float]]:
        """``(epoch, ARI with the previous clustering)`` of every clustering after the first
        (the first has no predecessor)."""
        efc = self.objective.efc
        return list(zip(efc.cluster_epochs[1:].tolist(), efc.stability, strict=True))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.epoch, self.log = state["epoch"], list(state["log"])
        for name in ("model", "objective", "augmenter", "optimizer", "normalizer"):
            getattr(self, name).load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        random.setstate(state["python_rng"])

    def train_epoch(self) -> dict[str, float]:
        """One pass over the training samples; returns the epoch means of the loss terms."""
        config = self.config
        self.model.train()
        self.objective.train()
        self.augmenter.train()
        # runs of a scene's targets in a random order: a batch encodes each run's agents once
        order = self.train.scenes.order(self.generator, scene_targets=config.scene_targets)
        order = order[: config.samples_per_epoch]
        batches = list(order.split(config.batch_size))
        loader = DataLoader(
            _Batches(self.train),
            batch_size=None,
            sampler=batches,
            num_workers=config.workers,
            multiprocessing_context="spawn" if config.workers else None,
        )
        totals: dict[str, float] = {}
        progress = tqdm(loader, desc=f"epoch {self.epoch + 1}/{config.epochs}", leave=False)
        for step, batch in enumerate(progress):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
                loss, terms = self._losses(batch)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            self.objective.step(self.epoch + (step + 1) / len(batches))
            for name, value in terms.items():
                totals[name] = totals.get(name, 0.0) + float(value.detach())
            progress.set_postfix(loss=f"{float(loss.detach()):.3f}")
        self.epoch += 1
        self.objective.on_epoch_end(self.epoch)
        means = {name: value / len(batches) for name, value in totals.items()}
        if self.epoch == config.epochs and config.mode_refit_epochs > 0:
            means["cls_refit"] = self.refit_mode_scorer()
        self.log.append({"epoch": float(self.epoch), **means})
        return means

    def refit_mode_scorer(self, epochs: int | None = None) -> float:
        """Fit `ModeScorer` on the current predictor's modes with L_cls alone, for ``epochs``
        passes (``None``: ``config.mode_refit_epochs``); returns the last pass's mean L_cls
        (NaN after no pass, or without a training sample that has a valid future step).

        Joint training fits the scorer to modes that keep moving; this fits it to the modes
        that evaluation reads. Only the scorer's parameters change; the model keeps its
        train/eval mode.
        """
        config, model = self.config, self.model
        epochs = config.mode_refit_epochs if epochs is None else epochs
        if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 0:
            raise ValueError(f"epochs must be an integer >= 0, got {epochs!r}")
        training = model.training
        model.eval()
        inputs, best = self._mode_targets()
        model.train(training)
        scorer = model.mode_scorer
        size = max(config.batch_size, min(config.mode_refit_batch_size, len(best) // 64))
        lr = config.lr * math.sqrt(size / config.batch_size)
        optimizer = torch.optim.Adam(scorer.parameters(), lr=lr, fused=True)
        last = float("nan")
        for _ in tqdm(range(epochs if len(best) else 0), desc="refit mode scorer", leave=False):
            order = torch.randperm(len(best), generator=self.generator)
            total = 0.0
            for indices in order.split(size):
                loss = F.cross_entropy(scorer(inputs.select(indices)), best[indices])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += float(loss.detach()) * len(indices)
            last = total / len(best)
        return last

    def _mode_targets(self) -> tuple[ModeInputs, Tensor]:
        """The scorer's inputs and the best mode of every training sample with a valid
        future step."""
        parts, best = [], []
        samples, scenes = self.train.samples, self.train.scenes
        for indices in scenes.order().split(_INFERENCE_BATCH):
            inputs = self.model.mode_inputs(scenes.batch(indices))
            future, future_valid = samples.future[indices], samples.future_valid[indices]
            keep = future_valid.any(dim=1)
            parts.append(inputs.select(keep))
            best.append(best_mode(inputs.loc, future, future_valid)[keep])
        return ModeInputs(*(torch.cat(part) for part in zip(*parts, strict=True))), torch.cat(best)

    def _losses(self, batch: Batch) -> tuple[Tensor, dict[str, Tensor]]:
        """The step's loss and its terms (for the log): L_task, the objective's terms and
        the augmenter's policy loss."""
        config = self.config
        scene = batch.scene
        history, history_valid = scene.history, scene.history_valid
        normalised = self.normalizer.transform(batch.attributes)
        output = self.model(scene)
        task = task_loss(output, batch.future, batch.future_valid)["total"]
        inputs: dict[str, Tensor] = {}
        if config.adp and output.attribute_values is not None:
            # the heads the decoder read (the objective's, shared with the model)
            inputs |= {"attributes": normalised, "attribute_values": output.attribute_values}
        policy = None
        if config.amcl or config.fdcl:
            view = self.augmenter(history, history_valid, normalised, generator=self.generator)
            # the views need only the embedding: no decoding of their modes
            if config.amcl:
                inputs["key"] = self.objective.key(scene, view.traj, view.valid)
            if config.fdcl_view == "key":
                second = inputs["key"]  # FDCL's second view: no second online pass
            else:
                # the view changes only the history: the surroundings' tokens are the original's
                second = self.model.embed(scene, view.traj, view.valid, context=output.context)
                if config.fdcl:
                    inputs["view"] = second
            if config.agta:
                # a view far from the original in embedding space is a harder, more useful view
                distance = 1 - torch.cosine_similarity(output.embedding, second, dim=1).detach()
                policy = self.augmenter.policy_loss(view, distance)
        objective = self.objective(output.embedding, batch.indices, **inputs)
        loss = task + objective.pop("loss")
        terms = {"task": task, **objective}
        if policy is not None:
            loss, terms["policy"] = loss + policy, policy
        return loss, terms


def train(
    config: TrainConfig,
    data: Prepared,
    out: Path,
    resume: bool = False,
    *,
    source: SourceConfig | None = None,
    name: str | None = None,
) -> Trainer:
    """Train to ``config.epochs``, checkpointing after each epoch; resume when asked. The
    checkpoint also holds ``source`` and ``name``, for evaluation."""
    trainer = Trainer(config, data, source=source, name=name)
    if resume and (out / CHECKPOINT).exists():
        state = load_checkpoint(out / CHECKPOINT)
        saved, wanted = dict(state["config"]), asdict(config)
        saved.pop("workers", None)
        wanted.pop("workers")
        if saved != wanted:
            changed = sorted(key for key in wanted if saved.get(key) != wanted[key])
            raise SystemExit(
                f"{out / CHECKPOINT} was trained with other settings ({', '.join(changed)}): "
                f"delete it or choose another --out"
            )
        trainer.load_state_dict(state)
        print(f"resumed at epoch {trainer.epoch}")
    while trainer.epoch < config.epochs:
        means = trainer.train_epoch()
        save_checkpoint(trainer, out)
        print(f"epoch {trainer.epoch}: " + "  ".join(f"{k} {v:.4f}" for k, v in means.items()))
    return trainer
