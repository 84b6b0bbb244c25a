"""Train the SAIL predictor with the library's long-tail components, on nuScenes or ETH/UCY.

``python -m examples.sail train --source nuscenes --dataroot PATH --out runs/nuscenes``
``python -m examples.sail train --source eth_ucy --root PATH/TO/eth_ucy --scene eth --out runs/eth``

Per step: L = L_task + λ1 L_attr + λ2 L_amcl + λ3 L_fdcl (paper: λ = 1, 1, 0.1). The long-tail
terms and all their state (the momentum copy, AMCL's queue, EFC, FDCL, the attribute heads and
the λ) are one `longtail_contrast.LongTailObjective`, the object a HiVT or QCNet user adds; the
trainer keeps what is the example's own: the data, the predictor, L_task and the augmenter's
policy loss. Per term:

* L_attr (ADP) supervises the attribute heads with the normalised (y_e, y_r, y_s) of each
  sample (y_e: the constant-velocity baseline's FDE, or another model's per-sample minFDE given
  with ``--baseline-fde``);
* the attribute-guided augmenter (AGTA) makes the second view of each history, and learns from
  the distance between the two views' embeddings (REINFORCE);
* L_amcl contrasts the online embedding with the momentum model's embedding of the second view;
* L_fdcl pulls the two views together under EFC's pseudo-labels (re-clustered after the warm-up
  and every few epochs); during the warm-up only with ``--fdcl-during-warmup`` (the paper trains
  AMCL alone there).

``--efc-normalize`` clusters L2-normalised embeddings and ``--projection-dim`` adds a projection
head before the contrastive terms (options of the objective; the paper has neither).

The ablations of the paper's Table 8 are flags: ``--no-agta`` (A: the augmenter's policy stays
uniform, i.e. one random strategy per sample), ``--no-adp`` (B: no L_attr), ``--no-amcl`` (C),
``--no-efc`` (D: pseudo-labels clustered once after the warm-up, then fixed), ``--no-fdcl``
(E). After the last epoch the mode scorer is fitted again on the final predictor's modes
(``mode_refit_epochs`` passes of L_cls alone; its inputs are detached, so nothing else
changes). A checkpoint with everything needed to resume is written atomically after each epoch;
``--resume`` continues from it. ``python -m examples.sail evaluate --run OUT`` writes the report.
"""

from __future__ import annotations

import argparse
import json
import math
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from longtail_contrast import AttributeGuidedAugmenter, LongTailObjective
from longtail_contrast.attributes import AttributeNormalizer

from ..data.prepared import Prepared, prepare
from ..data.samples import AgentSamples
from ..data.scenes import SceneBatch
from ..data.sources import SourceConfig, add_source_arguments, load_samples
from ..flags import add_fields, field_values, option
from ..model.baselines import load_fde
from ..model.losses import best_mode, task_loss
from ..model.predictor import SAILConfig, SAILPredictor
from ..model.scorer import ModeInputs
from .checkpoints import CHECKPOINT, load_checkpoint, save_checkpoint

PARTS = ("agta", "adp", "amcl", "efc", "fdcl")
_INFERENCE_BATCH = 256  # targets per forward pass without gradients


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in the checkpoint); defaults are the paper's.

    ``agta``, ``adp``, ``amcl``, ``efc`` and ``fdcl`` switch the long-tail parts on; each
    ``False`` is one ablation of the paper's Table 8. ``max_simplify`` and ``max_shift`` (m)
    scale the augmenter to the agents: the vehicle defaults, and 0.2 / 0.3 for pedestrians.
    ``workers`` does not change the results. ``samples_per_epoch`` caps an epoch to a fresh
    random subset of that many samples (``None``: all of them), to fit a CPU budget. A batch
    holds a scene's targets in runs of at most ``scene_targets`` (``None``: whole scenes),
    each run's agents encoded once (`data.scenes.Scenes.order`).
    ``mode_refit_epochs`` passes of L_cls alone fit the mode scorer on the final predictor's
    modes after the last epoch (0: the scorer keeps what joint training gave it). They cost a
    forward pass over the training samples, whose scorer inputs are held in memory
    (``N × (D + K D + 2 T_h + 2 K T_f)`` floats), and steps of the small scorer only: in
    batches as large as leave 64 steps per pass, between ``batch_size`` and
    ``mode_refit_batch_size``, with the learning rate scaled by the square root of the
    batch's ratio to ``batch_size`` (a step of the scorer costs about the same at 32 samples
    as at 512, so batches of 32 made the refit a third of a short ETH/UCY run).
    ``fdcl_during_warmup``, ``fdcl_view``, ``efc_normalize`` and ``projection_dim`` are the
    options of `LongTailObjective` of the same names (their defaults are the paper's reading);
    with ``fdcl_view="key"`` the step makes no second online pass, and the augmenter's reward
    is the distance to the momentum embedding of the view. ``bf16`` runs the loss terms under
    bfloat16 autocast (backward and the optimiser step outside it): faster only where the
    CPU has bf16 matrix units (AMX); measure with ``benchmarks/bench_sail_training.py``, which
    prints both, before choosing it.
    """

    epochs: int = option(120, "epochs (the paper's schedule is defined over 120)")
    batch_size: int = option(32, "targets per step")
    lr: float = option(5e-4, "Adam's learning rate")
    seed: int = option(0, "the run's seed (data order, initialisation, augmentation, EFC)")
    lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1)
    warmup_epochs: int = option(10, "epochs before the first clustering (AMCL alone)")
    recluster_every: int = option(5, "epochs between re-clusterings after the warm-up")
    num_clusters: int = 5
    queue_size: int = 4096
    num_negatives: int = 256
    momentum: tuple[float, float] = (0.95, 0.999)
    max_simplify: float = 0.5
    max_shift: float = 1.0
    agta: bool = option(True, "A: the attribute-guided augmenter learns its policy")
    adp: bool = option(True, "B: L_attr supervises the attribute heads")
    amcl: bool = option(True, "C: L_amcl against the momentum model")
    efc: bool = option(True, "D: re-cluster every few epochs (off: once, then fixed)")
    fdcl: bool = option(True, "E: L_fdcl under EFC's pseudo-labels")
    workers: int = option(0, "DataLoader workers (spawn)", minimum=0)
    samples_per_epoch: int | None = option(
        None, "a fresh random subset of this many training samples per epoch (default: all)",
        minimum=1,
    )  # fmt: skip
    scene_targets: int | None = 4
    mode_refit_epochs: int = option(
        16, "passes of L_cls alone that fit the mode scorer after the last epoch (0: none)",
        minimum=0,
    )  # fmt: skip
    mode_refit_batch_size: int = 512
    fdcl_during_warmup: bool = option(
        False, "FDCL from the first step (the paper: only after the first clustering)"
    )
    fdcl_view: str = option(
        "online", "FDCL's second view: a second online pass (the paper) or the momentum key",
        choices=("online", "key"),
    )  # fmt: skip
    efc_normalize: bool = option(False, "EFC clusters L2-normalised embeddings")
    projection_dim: int | None = option(
        None, "hidden width of a projection head before AMCL and FDCL (default: none)", minimum=1
    )
    bf16: bool = option(
        False, "the loss terms under bfloat16 autocast (faster only on CPUs with AMX: measure)"
    )
    model: SAILConfig = field(default_factory=SAILConfig)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The configuration `dataclasses.asdict` gave (e.g. a checkpoint's ``config``)."""
        values = dict(values)
        values["model"] = SAILConfig(**values["model"])
        values["lambdas"], values["momentum"] = tuple(values["lambdas"]), tuple(values["momentum"])
        return cls(**values)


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


NUSCENES_MODES = 25  # K on nuScenes (paper); ETH/UCY takes SAILConfig's default, 20


def build_parser(description: str) -> argparse.ArgumentParser:
    """The training flags: the source's and `TrainConfig`'s, generated from their fields, the
    model's K and D, and where the run goes."""
    parser = argparse.ArgumentParser(description=description)
    add_source_arguments(parser)
    group = parser.add_argument_group("training")
    add_fields(group, TrainConfig)
    group.add_argument(
        "--modes", type=int, default=None,
        help=f"K (default {NUSCENES_MODES} on nuScenes, {SAILConfig.num_modes} on ETH/UCY)",
    )  # fmt: skip
    add_fields(group, SAILConfig, only=("dim",))
    group.add_argument("--out", type=Path, default=Path("runs/sail"))
    group.add_argument(
        "--name", default=None, help="the run's name in reports (default: SAIL w/o <parts off>)"
    )
    group.add_argument("--resume", action="store_true")
    return parser


def model_config(args: argparse.Namespace, samples: AgentSamples) -> SAILConfig:
    """The paper's model for the source (K = 25 on nuScenes, 20 on ETH/UCY), sized to the
    samples' history and future."""
    modes = args.modes or (NUSCENES_MODES if args.source == "nuscenes" else SAILConfig.num_modes)
    return SAILConfig(
        num_modes=modes,
        history_steps=samples.history.shape[1],
        future_steps=samples.future.shape[1],
        dim=args.dim,
    )


def config_from_args(args: argparse.Namespace, samples: AgentSamples) -> TrainConfig:
    """The run's `TrainConfig` from the flags of `build_parser`: the augmenter scaled to the
    source's agents, the model to its samples."""
    pedestrians = args.source == "eth_ucy"
    return TrainConfig(
        **field_values(TrainConfig, args),
        max_simplify=0.2 if pedestrians else TrainConfig.max_simplify,
        max_shift=0.3 if pedestrians else TrainConfig.max_shift,
        model=model_config(args, samples),
    )


def run_training(args: argparse.Namespace) -> Trainer:
    """Train on the flags of `build_parser`; writes ``run.json`` and the checkpoint to
    ``args.out``."""
    source = SourceConfig(**field_values(SourceConfig, args))
    samples = load_samples(source, "train")
    fde = None if args.baseline_fde is None else load_fde(args.baseline_fde, len(samples))
    config = config_from_args(args, samples)
    args.out.mkdir(parents=True, exist_ok=True)
    # a record for people; evaluation reads the checkpoint's configuration
    flags = {key: str(value) for key, value in vars(args).items() if value is not None}
    (args.out / "run.json").write_text(json.dumps(flags, indent=2) + "\n")
    data = prepare(samples, fde)
    return train(config, data, args.out, args.resume, source=source, name=args.name)


def main(argv: list[str] | None = None) -> None:
    run_training(build_parser(__doc__.splitlines()[0]).parse_args(argv))
