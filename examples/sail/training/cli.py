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
from pathlib import Path

from ..data.prepared import prepare
from ..data.samples import AgentSamples
from ..data.sources import SourceConfig, add_source_arguments, load_samples
from ..flags import add_fields, field_values
from ..model.baselines import load_fde
from ..model.predictor import SAILConfig
from .config import TrainConfig
from .trainer import Trainer, train

__all__ = ["build_parser", "config_from_args", "main", "model_config", "run_training"]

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
