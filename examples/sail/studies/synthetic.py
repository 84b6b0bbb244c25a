"""The controlled study: SAIL on the generated traffic world, whose rare behaviours are known.

``python -m examples.sail synthetic-study --dataroot data/nuscenes-study --out results/synthetic``

The world of the demo (`traffic_world`, written in the nuScenes schema and read through
nuscenes-devkit) with longer scenes, so that the test split (``mini_val``) is large enough for
a Top 1 % of at least 100 samples. Each agent's rare behaviour (hard braking, lane change,
sharp turn, near miss) is labelled by construction (`traffic_world.sample_behaviour`), so the
tails can be read by the world's labels (`world_labels`) as well as by the paper's rankings.

Each (variant, seed) trains on ``mini_train`` at the demo's budget (8 epochs of a fresh random
subset per epoch, warm-up 2, re-clustering every epoch, K = 25, the mode scorer refitted after
the last epoch, which is the one evaluated: the first study gave the world no validation
split, so nothing was chosen there; the options come from the ETH/UCY validation choice), or
with ``--converged`` at the second study's budget, stopped on a validation world generated
apart (`SyntheticBudget.converged`). Every run is cached as
``OUT/VARIANT-sSEED.pt`` (per-sample test errors, written atomically), with
``OUT/baselines.pt`` (constant velocity's per-sample errors, the labels and the tokens), so an
interrupted study resumes; `study` reads the cache. A converged run that is interrupted goes
on from its last finished epoch (``OUT/.unfinished/``, `stopping.train_keeping_best`).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from longtail_contrast.metrics import min_ade, min_fde

from ..data.nuscenes_schema import ensure_database, prediction_tokens
from ..data.prepared import Prepared, prepare
from ..data.traffic_world import BEHAVIOURS, WorldOptions, sample_behaviour, simulate_world
from ..flags import add_fields, field_values, option
from ..model.baselines import constant_velocity
from ..model.errors import sample_errors
from ..model.predictor import SAILConfig
from ..training.config import TrainConfig
from ..training.trainer import Trainer
from .run_cache import is_cached, progress_path, run_file, save_result, store_run
from .stopping import train_keeping_best
from .variants import TRAINED, with_variant

__all__ = ["SyntheticBudget", "run", "variant_config", "world_labels"]

MODES = 25


@dataclass(frozen=True)
class SyntheticBudget:
    """The world and what one run may spend (the demo: 8 epochs, warm-up 2, re-clustering 1,
    every one of its ~3,500 training samples per epoch).

    With a ``val_world_seed`` the runs stop on validation, as ETH/UCY's converged ones
    (`eth_ucy_runs.Budget`): a second world of that seed, generated apart from the test
    scenes, gives the validation split (its ``mini_val``), and a run keeps its epoch of lowest
    validation minFDE, stopping after ``min_epochs`` once that has not improved for
    ``patience`` epochs. `converged` is the second study's budget.
    """

    scene_seconds: float = option(160.0, "seconds of every generated scene")
    world_seed: int = 0
    epochs: int = option(8, "epochs of the demo's budget (without --converged)", minimum=1)
    samples_per_epoch: int | None = 4096
    warmup_epochs: int = 2
    recluster_every: int = 1
    val_world_seed: int | None = None
    min_epochs: int = 0
    patience: int | None = None

    @classmethod
    def converged(
        cls, max_epochs: int = 96, min_epochs: int = 5, patience: int | None = None
    ) -> SyntheticBudget:
        """Epochs of one pass each, kept on a validation world of seed 1 (see the class); the
        warm-up, re-clustering and momentum are the paper's fractions of the cap, and the
        patience (by default) the whole cap: every run trains all its passes and keeps its best
        validation epoch. The cap is four times ETH/UCY's: at 24 passes the world's first run
        still improved at the last one, and at 48, 4 of its 15 runs kept their last pass, more
        than the converged criterion's 20 %. Shorter patiences stopped runs too early: at 3 of
        48 a run whose validation curve was still falling stopped on three noisy epochs, and at
        6 of 48 (ETH/UCY's fraction of its cap) `F` of seed 1, trained on through every pass,
        kept an epoch past the stop with a validation minFDE more than 10 % lower
        (`every_pass`)."""
        if patience is None:
            patience = max_epochs
        return cls(
            epochs=max_epochs,
            samples_per_epoch=None,
            warmup_epochs=max(1, round(max_epochs * 10 / 120)),
            recluster_every=max(1, round(max_epochs * 5 / 120)),
            val_world_seed=1,
            min_epochs=min_epochs,
            patience=patience,
        )


def world_labels(seed: int, options: WorldOptions) -> dict[str, str]:
    """Prediction token → behaviour label (one of `traffic_world.BEHAVIOURS`) of every
    prediction sample of the world ``seed`` with ``options`` (the world is a pure function of
    them, so it is simulated again rather than stored)."""
    world = simulate_world(seed, options)
    labels = {}
    for scene in world.scenes:
        pairs = scene.prediction_samples()
        for token, (agent, sample) in zip(prediction_tokens(scene, seed), pairs, strict=True):
            labels[token] = sample_behaviour(scene.agents[agent], sample)
    return labels


def variant_config(
    variant: str, seed: int, budget: SyntheticBudget, history_steps: int, future_steps: int
) -> TrainConfig:
    """The demo's training configuration with ``variant``'s fields."""
    config = TrainConfig(
        epochs=budget.epochs,
        seed=seed,
        warmup_epochs=budget.warmup_epochs,
        recluster_every=budget.recluster_every,
        samples_per_epoch=budget.samples_per_epoch,
        model=SAILConfig(num_modes=MODES, history_steps=history_steps, future_steps=future_steps),
    )
    return with_variant(config, variant)


def baselines(test: Prepared, labels: dict[str, str]) -> dict[str, object]:
    """Constant velocity's per-sample ``(ade, fde)`` on ``test``, each sample's world label
    and the tokens."""
    samples = test.samples
    positions = constant_velocity(samples.history, samples.future.shape[1], samples.history_valid)
    future, valid = samples.future, samples.future_valid
    missing = [token for token in samples.tokens if token not in labels]
    if missing:
        raise ValueError(f"{len(missing)} test samples have no world label, e.g. {missing[0]}")
    return {
        "cv1": (min_ade(positions, future, valid), min_fde(positions, future, valid)),
        "labels": [labels[token] for token in samples.tokens],
        "tokens": samples.tokens,
    }


def run(
    dataroot: Path,
    out: Path,
    variants: list[str],
    seeds: list[int],
    budget: SyntheticBudget,
    *,
    world_options: dict[str, float] | None = None,
) -> None:
    """Every missing (variant, seed) run, cached as it finishes. ``world_options`` are
    further `WorldOptions` fields (e.g. fewer vehicles, for a quick check)."""
    from ..data.nuscenes_source import NuScenesSource

    if budget.val_world_seed == budget.world_seed:
        raise ValueError("val_world_seed must differ from world_seed: validation apart")
    wanted = [
        (variant, seed)
        for seed in seeds
        for variant in variants
        if not is_cached(out / run_file(variant, seed), budget)
    ]
    if not wanted and (out / "baselines.pt").exists():
        return
    options = {"scene_seconds": budget.scene_seconds, **(world_options or {})}
    ensure_database(dataroot, seed=budget.world_seed, **options)
    train, test = (
        prepare(NuScenesSource(dataroot, "v1.0-mini", split).samples())
        for split in ("mini_train", "mini_val")
    )
    val = None
    if budget.val_world_seed is not None:
        val_root = dataroot.with_name(f"{dataroot.name}-val{budget.val_world_seed}")
        ensure_database(val_root, seed=budget.val_world_seed, **options)
        val = prepare(NuScenesSource(val_root, "v1.0-mini", "mini_val").samples())
    if not (out / "baselines.pt").exists():
        labels = world_labels(budget.world_seed, WorldOptions.from_kwargs(**options))
        save_result(baselines(test, labels), out / "baselines.pt")
    steps = train.samples.history.shape[1], train.samples.future.shape[1]
    for variant, seed in wanted:
        print(f"synthetic {variant} seed {seed}: training", flush=True)
        start = time.perf_counter()
        config = variant_config(variant, seed, budget, *steps)
        if val is None:  # the last epoch is evaluated, its mode scorer refitted
            trainer = Trainer(config, train)
            while trainer.epoch < budget.epochs:
                trainer.train_epoch()
            kept: dict[str, object] = {}
        else:  # the refit runs on the kept epoch
            trainer = Trainer(replace(config, mode_refit_epochs=0), train)
            kept = train_keeping_best(
                trainer,
                val,
                min_epochs=budget.min_epochs,
                patience=budget.patience,
                refit_epochs=config.mode_refit_epochs,
                label=f"synthetic {variant} seed {seed}: ",
                progress=progress_path(out, variant, seed),
            )
        result = sample_errors(trainer.model, test)
        result |= kept | {
            "budget": asdict(budget),
            "seconds": time.perf_counter() - start + float(kept.get("seconds_before_resume", 0.0)),
            "log": trainer.log,
        }
        store_run(result, out, variant, seed)
        print(
            f"synthetic {variant} seed {seed}: test {float(result['ade'].mean()):.3f}/"
            f"{float(result['fde'].mean()):.3f} ({result['seconds']:.0f} s)",
            flush=True,
        )


def label_subsets(labels: list[str]) -> dict[str, torch.Tensor]:
    """The ``world`` subsets: one ``(N,)`` bool mask per rare behaviour present, ``"Rest"``
    (the ordinary samples) and ``"All"``."""
    names = torch.tensor([BEHAVIOURS.index(label) for label in labels])
    subsets = {
        name: names == index
        for index, name in enumerate(BEHAVIOURS)
        if name != "ordinary" and bool((names == index).any())
    }
    subsets["Rest"] = names == BEHAVIOURS.index("ordinary")
    subsets["All"] = torch.ones(len(labels), dtype=torch.bool)
    return subsets


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataroot", type=Path, default=Path("data/nuscenes-study"))
    parser.add_argument("--out", type=Path, default=Path("results/synthetic"))
    parser.add_argument("--variants", nargs="+", default=["0", "F"], choices=TRAINED)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    add_fields(parser, SyntheticBudget)
    parser.add_argument(
        "--converged",
        action="store_true",
        help="SyntheticBudget.converged: passes until a validation world stops improving",
    )
    parser.add_argument(
        "--patience",
        type=int,
        help="with --converged: epochs without a lower validation minFDE before a run stops "
        "(default: the whole cap, so that every pass is trained)",
    )
    args = parser.parse_args(argv)
    if args.patience is not None and (not args.converged or args.patience < 1):
        parser.error("--patience takes a positive number of epochs, with --converged")
    budget = (
        replace(SyntheticBudget.converged(patience=args.patience), scene_seconds=args.scene_seconds)
        if args.converged
        else SyntheticBudget(**field_values(SyntheticBudget, args))
    )
    run(args.dataroot, args.out, args.variants, args.seeds, budget)
