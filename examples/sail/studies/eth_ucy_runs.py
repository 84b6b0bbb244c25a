"""ETH/UCY leave-one-scene-out: SAIL, its Table 8 ablations, the plain predictor, constant velocity.

``python -m examples.sail benchmark --root PATH/TO/eth_ucy --out runs/eth_ucy``

For each of the five scenes, every variant trains on the scene's ``train`` split, keeps the
epoch with the lowest best-of-20 minFDE on (a fixed subset of) ``val`` and is evaluated on
``test``: 8 observed → 12 predicted steps at 0.4 s, best-of-20 minADE/minFDE per sample and
minADE_1/minFDE_1 of the most probable mode (after the mode scorer is refitted on the kept
epoch's modes).

Variants (the paper's Table 8 letters): ``F`` full SAIL; ``A`` without AGTA (the augmenter's
policy stays uniform: one random strategy per sample); ``B`` without attribute supervision;
``C`` without AMCL; ``D`` static clustering (EFC once after the warm-up); ``E`` without FDCL;
``0`` the plain predictor (no attribute heads, no augmentation, no contrastive loss); ``H`` a
diagnostic, not in the paper: variant 0 with the attribute heads (the architecture of A–F
without any of their losses); ``cv1`` constant velocity; ``cv20`` sampled constant velocity
(the last velocity turned by an angle drawn from N(0, 25°), 20 samples; Schöller et al. 2020).
The options of `LongTailObjective` are variants too, each ``F`` with one option changed:
``Fw`` FDCL during the warm-up as well, ``Fn`` EFC on L2-normalised embeddings, ``Fp`` a
projection head (hidden width 64) before AMCL and FDCL, ``Fk`` FDCL on the momentum key
(no second online pass); ``--variants`` names them (the default
is the Table 8 set). Every run also keeps its per-window errors on the validation subset, from
which `selection` chooses among the options.

Every trained run is cached under ``OUT/SCENE/VARIANT-sSEED.pt`` (per-sample test and
validation errors, the selected epoch, its validation error, the training time), written
atomically, so an interrupted benchmark resumes where it stopped, a run cut off part-way from
its last finished epoch (``OUT/SCENE/.unfinished/``); ``--variants`` and ``--seeds`` choose
what to add. ``--report`` then (re)writes the tables from whatever is cached
(`eth_ucy_report`): ``eth_ucy.csv``, ``eth_ucy_tables.md`` and ``eth_ucy_tails.png``.

The tables end with constant velocity under a second protocol, the one of the constant-velocity
paper's code (`truncated_windows`), because its published figures are measured that way.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from longtail_contrast.metrics import min_ade, min_fde

from ..data.eth_ucy import FUTURE, OBSERVED, SCENES, EthUcySource, read_tracks
from ..data.prepared import Prepared, prepare
from ..flags import add_fields, field_values, option
from ..model.baselines import constant_velocity
from ..model.errors import sample_errors
from ..model.predictor import SAILConfig
from ..training.config import TrainConfig
from ..training.trainer import Trainer
from .eth_ucy_report import (
    collect,
    plot_tails,
    pooled_report,
    report_markdown,
    scenes_present,
    section,
    write_csv,
)
from .run_cache import is_cached, progress_path, run_file, save_result, store_run
from .stopping import train_keeping_best
from .variants import TABLE8, TRAINED, with_variant

CV_ANGLE_STD = math.radians(25.0)
MODES = 20


@dataclass(frozen=True)
class Budget:
    """What one trained run may spend (the paper: 120 epochs of every window, on a GPU).

    The default is the half-pass budget of the first study: 8 epochs of 2,048 windows.
    ``samples_per_epoch=None`` makes an epoch one pass over the training windows. With a
    ``patience``, a run stops once ``min_epochs`` are done and the validation minFDE has not
    improved for ``patience`` epochs (``epochs`` is then the cap). `converged` is the second
    study's budget.
    """

    epochs: int = option(8, "epochs of the half-pass budget (without --converged)", minimum=1)
    samples_per_epoch: int | None = option(
        2048, "training windows per epoch of the half-pass budget, a fresh random subset",
        minimum=1,
    )  # fmt: skip
    warmup_epochs: int = 2
    recluster_every: int = 2
    val_samples: int = 2000
    max_neighbours: int = 16
    mode_refit_epochs: int = TrainConfig.mode_refit_epochs
    min_epochs: int = 0
    patience: int | None = None

    @classmethod
    def converged(cls, max_epochs: int = 24, min_epochs: int = 5, patience: int = 3) -> Budget:
        """Epochs of one pass each, at least ``min_epochs`` (5 passes) and on until the
        validation minFDE has not improved for ``patience`` epochs, at most ``max_epochs``;
        the warm-up, the re-clustering period and the momentum schedule are the paper's
        fractions of the cap (10/120, 5/120, all of it)."""
        return cls(
            epochs=max_epochs,
            samples_per_epoch=None,
            warmup_epochs=max(1, round(max_epochs * 10 / 120)),
            recluster_every=max(1, round(max_epochs * 5 / 120)),
            min_epochs=min_epochs,
            patience=patience,
        )


def variant_config(variant: str, seed: int, budget: Budget) -> TrainConfig:
    """The training configuration of one variant: the paper's defaults within the budget."""
    model = SAILConfig(num_modes=MODES, history_steps=OBSERVED, future_steps=FUTURE)
    config = TrainConfig(
        epochs=budget.epochs,
        seed=seed,
        warmup_epochs=budget.warmup_epochs,
        recluster_every=budget.recluster_every,
        samples_per_epoch=budget.samples_per_epoch,
        mode_refit_epochs=0,  # train_variant refits the scorer on the epoch it keeps
        max_simplify=0.2,  # pedestrian scale, see the augmentation docs
        max_shift=0.3,
        model=model,
    )
    return with_variant(config, variant)


def sampled_constant_velocity(history: Tensor, samples: int, seed: int) -> Tensor:
    """``(N, T_obs, 2)`` -> ``(N, samples, 12, 2)``: constant velocity, its last velocity
    turned by angles drawn from N(0, 25°) (the first sample keeps it)."""
    straight = constant_velocity(history, FUTURE)  # (N, 1, T, 2)
    generator = torch.Generator().manual_seed(seed)
    angles = CV_ANGLE_STD * torch.randn(history.shape[0], samples, generator=generator)
    angles[:, 0] = 0.0
    cos, sin = torch.cos(angles)[..., None], torch.sin(angles)[..., None]
    offset = straight - history[:, -1, None, None]
    turned = torch.stack(
        [cos * offset[..., 0] - sin * offset[..., 1], sin * offset[..., 0] + cos * offset[..., 1]],
        dim=-1,
    )
    return history[:, -1, None, None] + turned


def constant_velocity_errors(data: Prepared, samples: int, seed: int) -> tuple[Tensor, Tensor]:
    """``(N,)`` best-of-``samples`` minADE and minFDE of `sampled_constant_velocity`."""
    positions = sampled_constant_velocity(data.samples.history, samples, seed)
    return min_ade(positions, data.samples.future), min_fde(positions, data.samples.future)


def truncated_windows(tracks: list[np.ndarray]) -> tuple[Tensor, Tensor]:
    """The windows of the constant-velocity paper's code: every start along every track,
    20 annotations where the track has them, down to 10 (8 observed + 2 future) at its end.

    Returns ``(W, 20, 2)`` positions (zeros past a track's end) and ``(W, 12)`` bool, True
    on the future steps a window has.
    """
    length, shortest = OBSERVED + FUTURE, OBSERVED + 2
    positions, valid = [], []
    for track in tracks:
        for start in range(len(track) - shortest + 1):
            window = track[start : start + length]
            padded = np.zeros((length, 2))
            padded[: len(window)] = window
            positions.append(padded)
            valid.append(np.arange(FUTURE) < len(window) - OBSERVED)
    if not positions:
        return torch.zeros(0, length, 2), torch.zeros(0, FUTURE, dtype=torch.bool)
    return torch.from_numpy(np.stack(positions)), torch.from_numpy(np.stack(valid))


def truncated_protocol_constant_velocity(
    root: Path, scene: str, seed: int = 0
) -> dict[str, tuple[float, float]]:
    """Mean minADE/minFDE of ``cv1`` and ``cv20`` on a scene's test split under the
    constant-velocity paper's protocol (`truncated_windows`; ADE over the steps a window
    has, FDE at its last one), which is where its published 0.39/0.83 and 0.28/0.56 come
    from. The trained variants are never scored this way."""
    files = EthUcySource(root, scene, "test").files
    tracks = [track for path in files for track in read_tracks(path)]
    positions, valid = truncated_windows(tracks)
    history, future = positions[:, :OBSERVED], positions[:, OBSERVED:]
    errors = {}
    for name, samples in (("cv1", 1), ("cv20", MODES)):
        predicted = sampled_constant_velocity(history, samples, seed)
        errors[name] = (
            float(min_ade(predicted, future, valid).mean()),
            float(min_fde(predicted, future, valid).mean()),
        )
    return errors


def train_variant(
    variant: str,
    seed: int,
    train: Prepared,
    val: Prepared,
    test: Prepared,
    budget: Budget,
    *,
    progress: Path | None = None,
) -> dict[str, object]:
    """Train, keep the epoch with the lowest validation minFDE (best of 20, which the mode
    probabilities do not change), refit its mode scorer, evaluate it on ``test``. With a
    patience, stop early (see `Budget`); the result records the validation curve. With a
    ``progress`` file, an interrupted run goes on from its last finished epoch
    (`stopping.train_keeping_best`)."""
    start = time.perf_counter()
    trainer = Trainer(variant_config(variant, seed, budget), train)
    kept = train_keeping_best(
        trainer,
        val,
        min_epochs=budget.min_epochs,
        patience=budget.patience,
        refit_epochs=budget.mode_refit_epochs,
        progress=progress,
    )
    return {
        **sample_errors(trainer.model, test),
        "val": sample_errors(trainer.model, val),
        **kept,
        "seconds": time.perf_counter() - start + float(kept["seconds_before_resume"]),
        "budget": asdict(budget),
        "log": trainer.log,
    }


def run(
    root: Path,
    out: Path,
    scenes: list[str],
    seeds: list[int],
    budget: Budget,
    variants: tuple[str, ...] = TRAINED,
) -> None:
    """Every missing (scene, variant, seed) run, cached as it finishes."""
    for scene in scenes:
        wanted = [
            (variant, seed)
            for seed in seeds
            for variant in variants
            if not is_cached(out / scene / run_file(variant, seed), budget)
        ]
        baselines = out / scene / "baselines.pt"
        if not wanted and baselines.exists():
            continue
        splits = {
            split: prepare(EthUcySource(root, scene, split).samples(budget.max_neighbours))
            for split in ("train", "val", "test")
        }
        val = splits["val"]
        if len(val) > budget.val_samples:  # a fixed, seed-independent subset
            keep = torch.randperm(len(val), generator=torch.Generator().manual_seed(0))
            val = val.select(keep[: budget.val_samples].sort().values)
        if not baselines.exists() or "val_cv1" not in torch.load(baselines, weights_only=False):
            cv1, cv20 = (constant_velocity_errors(splits["test"], k, 0) for k in (1, MODES))
            result = {"cv1": cv1, "cv20": cv20, "tokens": splits["test"].samples.tokens}
            result["val_cv1"] = constant_velocity_errors(val, 1, 0)  # ranks the val tails
            save_result(result, baselines)
        for variant, seed in wanted:
            print(f"{scene} {variant} seed {seed}: training", flush=True)
            progress = progress_path(out / scene, variant, seed)
            result = train_variant(
                variant, seed, splits["train"], val, splits["test"], budget, progress=progress
            )
            store_run(result, out / scene, variant, seed)
            print(
                f"{scene} {variant} seed {seed}: test {float(result['ade'].mean()):.3f}/"
                f"{float(result['fde'].mean()):.3f} (epoch {result['epoch']}, "
                f"{result['seconds']:.0f} s)",
                flush=True,
            )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True, help="folder with eth/, hotel/, ...")
    parser.add_argument("--out", type=Path, default=Path("runs/eth_ucy"))
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--variants", nargs="+", default=list(TABLE8), choices=TRAINED)
    add_fields(parser, Budget)
    parser.add_argument(
        "--converged",
        action="store_true",
        help="the converged budget (Budget.converged): passes until validation stops improving",
    )
    parser.add_argument("--report", type=Path, default=None, help="write the CSV and tables here")
    parser.add_argument("--report-only", action="store_true", help="train nothing")
    parser.add_argument(
        "--heldout-seed",
        type=int,
        default=None,
        help="variant 0 of this seed ranks the pooled tails (plain_heldout) and is not compared",
    )
    args = parser.parse_args(argv)
    budget = Budget.converged() if args.converged else Budget(**field_values(Budget, args))
    if not args.report_only:
        run(args.root, args.out, args.scenes, args.seeds, budget, tuple(args.variants))
    if args.report is not None:
        rows = collect(args.out, args.scenes)
        write_csv(rows, args.report / "eth_ucy.csv")
        truncated = {
            scene: truncated_protocol_constant_velocity(args.root, scene)
            for scene in scenes_present(rows, args.scenes)
        }
        tables = report_markdown(rows, args.scenes, truncated)
        tables += "\n" + section(
            "pooled", pooled_report(rows, args.out, args.scenes, args.heldout_seed)
        )
        (args.report / "eth_ucy_tables.md").write_text(tables)
        plot_tails(rows, args.scenes, args.report / "eth_ucy_tails.png")
        print(f"wrote eth_ucy.csv, eth_ucy_tables.md and eth_ucy_tails.png to {args.report}")
