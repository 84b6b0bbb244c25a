"""Training throughput of the reference SAIL predictor, in samples per second.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_sail_training.py``). The batches
are ETH/UCY-shaped (the benchmark's configuration): pedestrians observed for 8 steps and
predicted for 12 at 0.4 s, each with 16 neighbours, K = 20 modes, D = 32, no map. One step is
what `Trainer.train_epoch` does per batch: the loss terms (for full SAIL: the online pass, the
augmenter's view, the momentum pass and the online pass over the view, AMCL, FDCL, the
attribute loss and the policy loss), backward, the optimizer step and the momentum update.

For each batch size, full SAIL (variant ``F``) and the plain predictor (variant ``0``: no
attribute heads, no augmentation, no contrastive term) are timed alternately, medians of
``--repeats`` steps after warm-up; the line prints both throughputs and their ratio (how
much the long-tail parts cost), and again with FDCL on the momentum key (``fdcl_view="key"``:
no second online pass). A last line times the second view's pass alone (forward and
backward) with the first pass's neighbour tokens reused (`SAILPredictor.embed` with
``context``, what the trainer does) against encoding every neighbour again.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch
from _timing import interleaved_medians

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's examples/

from examples.sail.data.samples import AgentSamples
from examples.sail.model.predictor import SAILConfig
from examples.sail.training.trainer import PARTS, TrainConfig, Trainer, prepare

HISTORY, FUTURE, NEIGHBOURS, MODES, DT = 8, 12, 16, 20, 0.4


def pedestrians(n: int, seed: int) -> AgentSamples:
    """``n`` walkers at 0.5–2 m/s with gently turning paths, each with 16 neighbours."""
    generator = torch.Generator().manual_seed(seed)
    steps = HISTORY + FUTURE
    speed = 0.5 + 1.5 * torch.rand(n, NEIGHBOURS + 1, 1, generator=generator)
    turn = 0.05 * torch.randn(n, NEIGHBOURS + 1, 1, generator=generator)
    heading = turn * torch.arange(steps).float() + 2 * math.pi * torch.rand(
        n, NEIGHBOURS + 1, 1, generator=generator
    )
    step = DT * speed.unsqueeze(-1) * torch.stack([heading.cos(), heading.sin()], dim=-1)
    start = 8 * torch.randn(n, NEIGHBOURS + 1, 1, 2, generator=generator)
    tracks = start + step.cumsum(dim=2)
    tracks = tracks - tracks[:, :1, HISTORY - 1 : HISTORY]  # the target's current position
    target, others = tracks[:, 0], tracks[:, 1:]
    return AgentSamples(
        history=target[:, :HISTORY],
        history_valid=torch.ones(n, HISTORY, dtype=torch.bool),
        future=target[:, HISTORY:],
        future_valid=torch.ones(n, FUTURE, dtype=torch.bool),
        neighbours=others,
        neighbours_valid=torch.ones(n, NEIGHBOURS, steps, dtype=torch.bool),
        origin=torch.zeros(n, 2),
        heading=torch.zeros(n),
        dt=DT,
        tokens=tuple(f"walker-{i}" for i in range(n)),
    )


def trainer(full: bool, batch_size: int, data: object, fdcl_view: str = "online") -> Trainer:
    config = TrainConfig(
        epochs=8,
        batch_size=batch_size,
        max_simplify=0.2,
        max_shift=0.3,
        fdcl_view=fdcl_view if full else "online",
        model=SAILConfig(num_modes=MODES, history_steps=HISTORY, future_steps=FUTURE,
                         use_attribute_heads=full),
        **{part: full for part in PARTS},
    )  # fmt: skip
    return Trainer(config, data)


def step(run: Trainer, indices: torch.Tensor) -> None:
    """One training step of `Trainer.train_epoch` on the samples at ``indices``."""
    batch = run.train.samples.select(indices)
    loss, _ = run._losses(indices, batch, run.train.attributes.values[indices])
    run.optimizer.zero_grad()
    loss.backward()
    run.optimizer.step()
    run.objective.step(0.5)


def throughputs(
    data: object, batch_size: int, repeats: int, fdcl_view: str = "online"
) -> tuple[float, float]:
    """Samples per second of full SAIL and of the plain predictor, timed alternately."""
    full = trainer(True, batch_size, data, fdcl_view)
    plain = trainer(False, batch_size, data)
    # pseudo-labels for FDCL, as after the warm-up
    efc = full.objective.efc
    efc.update(torch.randn(len(data), full.config.model.dim), torch.arange(len(data)))
    efc.recluster()
    generator = torch.Generator().manual_seed(1)

    def indices() -> torch.Tensor:
        return torch.randint(len(data), (batch_size,), generator=generator)

    ours, baseline = interleaved_medians(
        lambda: step(full, indices()), lambda: step(plain, indices()), repeats=repeats
    )
    return batch_size / ours, batch_size / baseline


def view_pass(data: object, batch_size: int, repeats: int) -> tuple[float, float]:
    """Seconds of the view's embedding pass (forward and backward), reusing the original's
    surroundings and re-encoding them, timed alternately."""
    run = trainer(True, batch_size, data)
    batch = run.train.samples.select(torch.arange(batch_size))
    neighbours, neighbours_valid = batch.observed_neighbours
    surroundings = (neighbours, neighbours_valid, batch.lanes)
    history = batch.history + 0.1  # a shifted view

    def embed(reuse: bool) -> None:
        output = run.model(batch.history, batch.history_valid, *surroundings)
        context = output.context if reuse else None
        view = run.model.embed(history, batch.history_valid, *surroundings, context=context)
        view.sum().backward()

    return interleaved_medians(lambda: embed(True), lambda: embed(False), repeats=repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = prepare(pedestrians(2048, seed=0))
    for batch_size in args.batch_sizes:
        for fdcl_view, label in (("online", "full SAIL"), ("key", "full SAIL, FDCL on the key")):
            full, plain = throughputs(data, batch_size, args.repeats, fdcl_view)
            print(
                f"SAIL training step, batch {batch_size} ({args.threads} threads): {label} "
                f"{full:.0f} samples/s | plain predictor {plain:.0f} samples/s | time ratio "
                f"{plain / full:.2f}",
                flush=True,
            )
    size = args.batch_sizes[0]
    reused, again = view_pass(data, size, args.repeats)
    print(
        f"online pass + view pass with backward, batch {size}: neighbour tokens reused "
        f"{1e3 * reused:.1f} ms | encoded again {1e3 * again:.1f} ms | time ratio "
        f"{again / reused:.2f}",
        flush=True,
    )


if __name__ == "__main__":
    main()
