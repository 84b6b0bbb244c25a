"""Train and evaluate the SAIL predictor on ETH/UCY with the library's long-tail components.

``python -m examples.sail.train --root PATH/TO/eth_ucy --scene eth --epochs 120 --out runs/eth``

Per step: L = L_task + λ1 L_attr + λ2 L_amcl + λ3 L_fdcl (paper: λ = 1, 1, 0.1), where

* L_attr supervises the attribute heads with the normalised (y_e, y_r, y_s) of each window
  (y_e: the constant-velocity baseline's FDE);
* the attribute-guided augmenter makes the second view of each history, and learns from the
  distance between the two views' embeddings (REINFORCE);
* L_amcl contrasts the online embedding with the momentum model's embedding of the second view;
* L_fdcl pulls the two views together under EFC's pseudo-labels (re-clustered after the
  warm-up and every few epochs).

Each long-tail part can be switched off (``--no-attributes``, ``--no-augment``, ``--no-amcl``,
``--no-fdcl``). A checkpoint with everything needed to resume is written atomically after each
epoch; ``--resume`` continues from it. The evaluation writes ``report.md``: minADE/minFDE of the
K modes over Top 1-5 % / Rest / All by the constant-velocity baseline's FDE.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from longtail_contrast import (
    AMCLLoss,
    AttributeGuidedAugmenter,
    CosineMomentumSchedule,
    EvolvingFeatureClustering,
    FDCLLoss,
    MomentumEncoder,
    attribute_loss,
)
from longtail_contrast.attributes import (
    AttributeNormalizer,
    collision_risk,
    prediction_error,
    state_complexity,
)
from longtail_contrast.metrics import format_table, long_tail_table, min_ade, min_fde

from .baselines import constant_velocity
from .eth_ucy import DT, FUTURE, OBSERVED, EthUcySource, TrajectoryWindows
from .losses import task_loss
from .model import SAILConfig, SAILPredictor

CHECKPOINT = "checkpoint.pt"


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in the checkpoint)."""

    epochs: int = 120
    batch_size: int = 32
    lr: float = 5e-4
    seed: int = 0
    lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1)
    warmup_epochs: int = 10
    recluster_every: int = 5
    num_clusters: int = 5
    queue_size: int = 4096
    num_negatives: int = 256
    attributes: bool = True
    augment: bool = True
    amcl: bool = True
    fdcl: bool = True
    model: SAILConfig = field(default_factory=SAILConfig)


@dataclass
class Prepared:
    """Model inputs of a split in the agent frame, and the attributes of each window."""

    history: Tensor
    future: Tensor
    neighbours: Tensor
    neighbours_valid: Tensor
    attributes: Tensor  # (N, 3): y_e, y_r, y_s

    def __len__(self) -> int:
        return self.history.shape[0]


def prepare(windows: TrajectoryWindows) -> Prepared:
    """Agent-frame inputs and the three long-tail attributes of every window."""
    local = windows.to_agent_frame()
    track = torch.cat([local.history, local.future], dim=1)
    baseline = constant_velocity(local.history, FUTURE)
    attributes = torch.stack(
        [
            prediction_error(baseline, local.future),
            collision_risk(track, local.neighbours, DT, others_valid=local.neighbours_valid),
            state_complexity(track, DT),
        ],
        dim=1,
    )
    return Prepared(
        local.history,
        local.future,
        local.neighbours[:, :, :OBSERVED],
        local.neighbours_valid[:, :, :OBSERVED],
        attributes,
    )


class Trainer:
    """The training state of one run; `state_dict` holds all of it."""

    def __init__(self, config: TrainConfig, train: Prepared) -> None:
        self.config = config
        self.train = train
        torch.manual_seed(config.seed)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.model = SAILPredictor(config.model)
        self.key_model = MomentumEncoder(
            self.model, CosineMomentumSchedule(0.95, 0.999, total=config.epochs)
        )
        self.augmenter = AttributeGuidedAugmenter()
        parameters = list(self.model.parameters()) + list(self.augmenter.parameters())
        self.optimizer = torch.optim.Adam(parameters, lr=config.lr)
        dim = config.model.dim
        self.amcl = AMCLLoss(dim, config.queue_size, config.num_negatives)
        self.fdcl = FDCLLoss()
        self.efc = EvolvingFeatureClustering(
            len(train), dim, config.num_clusters, config.warmup_epochs, config.recluster_every
        )
        self.normalizer = AttributeNormalizer().fit(train.attributes)
        self.epoch = 0

    def state_dict(self) -> dict:
        return {
            "config": asdict(self.config),
            "epoch": self.epoch,
            "model": self.model.state_dict(),
            "key_model": self.key_model.state_dict(),
            "augmenter": self.augmenter.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "amcl": self.amcl.state_dict(),
            "efc": self.efc.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.epoch = state["epoch"]
        for name in ("model", "key_model", "augmenter", "optimizer", "amcl", "efc", "normalizer"):
            getattr(self, name).load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])

    def train_epoch(self) -> dict[str, float]:
        """One pass over the training windows; returns the epoch means of the loss terms."""
        config, data = self.config, self.train
        self.model.train()
        order = torch.randperm(len(data), generator=self.generator)
        batches = order.split(config.batch_size)
        totals: dict[str, float] = {}
        for step, indices in enumerate(tqdm(batches, desc=f"epoch {self.epoch + 1}", leave=False)):
            terms = self._losses(indices)
            loss = sum(terms.values())
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            self.key_model.update(self.epoch + (step + 1) / len(batches))
            for name, value in terms.items():
                totals[name] = totals.get(name, 0.0) + float(value.detach())
        self.epoch += 1
        self.efc.step(self.epoch)
        return {name: value / len(batches) for name, value in totals.items()}

    def _losses(self, indices: Tensor) -> dict[str, Tensor]:
        config, data = self.config, self.train
        history, neighbours = data.history[indices], data.neighbours[indices]
        neighbours_valid = data.neighbours_valid[indices]
        history_valid = torch.ones(history.shape[:2], dtype=torch.bool)
        normalised = self.normalizer.transform(data.attributes[indices])
        output = self.model(history, history_valid, neighbours, neighbours_valid)
        terms = {"task": task_loss(output, data.future[indices])["total"]}
        lambda_attr, lambda_amcl, lambda_fdcl = config.lambdas
        if config.attributes and output.attribute_values is not None:
            terms["attr"] = lambda_attr * attribute_loss(output.attribute_values, normalised)
        if not (config.amcl or config.fdcl):
            return terms
        if config.augment:
            view = self.augmenter(history, history_valid, normalised, generator=self.generator)
            view_history, view_valid = view.traj, view.valid
        else:
            view_history, view_valid = history, history_valid
        if config.amcl:
            key = self.key_model(view_history, view_valid, neighbours, neighbours_valid).embedding
            terms["amcl"] = lambda_amcl * self.amcl(output.embedding, key, indices=indices)
        second = self.model(view_history, view_valid, neighbours, neighbours_valid).embedding
        if config.fdcl:
            views = torch.stack([output.embedding, second], dim=1)
            terms["fdcl"] = lambda_fdcl * self.fdcl(views, self.efc.labels(indices))
        if config.augment:
            # a view far from the original in embedding space is a harder, more useful view
            distance = 1 - torch.cosine_similarity(output.embedding, second, dim=1).detach()
            terms["policy"] = self.augmenter.policy_loss(view, distance)
        self.efc.update(output.embedding.detach(), indices)
        return terms


def save_checkpoint(trainer: Trainer, folder: Path) -> Path:
    """Write the checkpoint atomically: a temporary file, then a rename."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CHECKPOINT
    temporary = folder / f".{CHECKPOINT}.tmp"
    torch.save(trainer.state_dict(), temporary)
    os.replace(temporary, path)
    return path


@torch.no_grad()
def evaluate(model: SAILPredictor, data: Prepared) -> dict[str, dict[str, float]]:
    """minADE/minFDE of all K modes over the subsets by the constant-velocity FDE."""
    model.eval()
    history_valid = torch.ones(data.history.shape[:2], dtype=torch.bool)
    positions, _ = model.predict(
        data.history, history_valid, data.neighbours, data.neighbours_valid
    )
    metrics = {"minADE": min_ade(positions, data.future), "minFDE": min_fde(positions, data.future)}
    return long_tail_table(metrics, rank_by=data.attributes[:, 0])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", required=True, help="folder with eth/, hotel/, univ/, ...")
    parser.add_argument("--scene", default="eth")
    parser.add_argument("--epochs", type=int, default=120)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/sail"))
    parser.add_argument("--resume", action="store_true")
    for part in ("attributes", "augment", "amcl", "fdcl"):
        parser.add_argument(f"--no-{part}", dest=part, action="store_false")
    args = parser.parse_args(argv)
    config = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        seed=args.seed,
        attributes=args.attributes,
        augment=args.augment,
        amcl=args.amcl,
        fdcl=args.fdcl,
    )
    train = prepare(EthUcySource(args.root, args.scene, "train").windows())
    test = prepare(EthUcySource(args.root, args.scene, "test").windows())
    trainer = Trainer(config, train)
    if args.resume and (args.out / CHECKPOINT).exists():
        trainer.load_state_dict(torch.load(args.out / CHECKPOINT, weights_only=False))
    while trainer.epoch < config.epochs:
        means = trainer.train_epoch()
        save_checkpoint(trainer, args.out)
        print(f"epoch {trainer.epoch}: " + "  ".join(f"{k} {v:.4f}" for k, v in means.items()))
    table = evaluate(trainer.model, test)
    report = f"# SAIL on ETH/UCY {args.scene} (test)\n\n" + format_table({"SAIL": table}) + "\n"
    (args.out / "report.md").write_text(report)
    print(report)


if __name__ == "__main__":
    main()
