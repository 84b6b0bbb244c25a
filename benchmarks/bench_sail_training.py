"""Training throughput of the reference SAIL predictor, in samples (target windows) per second.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_sail_training.py``). The batches
are ETH/UCY-shaped (the benchmark's configuration): windows of 39 pedestrians seen at some
step, 9 of them targets (present at all 20 steps, as ETH/UCY's 9.2 targets per window), each
target keeping its 16 nearest neighbours, observed for 8 steps and predicted for 12 at 0.4 s,
K = 20 modes, D = 32, no map. Batches hold a window's targets in runs of at most
`TrainConfig.scene_targets` (4), as the trainer cuts them, each run's pedestrians encoded
once. One step is what `Trainer.train_epoch` does per batch: the loss terms (for full SAIL:
the online pass, the augmenter's view, the momentum pass and the online pass over the view,
AMCL, FDCL, the attribute loss and the policy loss), backward, the optimizer step and the
momentum update.

For each batch size, full SAIL under bfloat16 autocast and in float32 are timed alternately
(`TrainConfig.bf16`: worth it only where the CPU has AMX), then full SAIL (variant ``F``) and
the plain predictor (variant ``0``: no attribute heads, no augmentation, no contrastive
term), medians of ``--repeats`` steps after warm-up; each line prints both throughputs and
their time ratio (how much the long-tail parts cost), and again with FDCL on the momentum key
(``fdcl_view="key"``: no second online pass). A last line times the second view's pass alone
(forward and backward) with the first pass's agent tokens reused (`SAILPredictor.embed` with
``context``, what the trainer does) against encoding every agent again. The first line names
the CPU (`_timing.cpu_name`).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch
from _timing import cpu_name, interleaved_medians

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's examples/

from examples.sail.data.prepared import prepare
from examples.sail.data.samples import AgentSamples, keep_nearest, to_frame
from examples.sail.model.predictor import SAILConfig
from examples.sail.training.config import PARTS, TrainConfig
from examples.sail.training.trainer import Trainer, _Batches

HISTORY, FUTURE, NEIGHBOURS, MODES, DT = 8, 12, 16, 20, 0.4
PEOPLE, TARGETS = 39, 9  # per window, as ETH/UCY's


def pedestrians(windows: int, seed: int) -> AgentSamples:
    """``windows`` crowds of 39 walkers at 0.5–2 m/s on gently turning paths; 9 are seen at
    every step (the targets), the others enter or leave during the window. A batch of 32
    targets then holds about 85 distinct observed pedestrians (the training splits of eth
    and univ: 88 and 82)."""
    generator = torch.Generator().manual_seed(seed)
    steps = HISTORY + FUTURE
    shape = (windows, PEOPLE, 1)
    speed = 0.5 + 1.5 * torch.rand(shape, generator=generator)
    turn = 0.05 * torch.randn(shape, generator=generator)
    start_heading = 2 * math.pi * torch.rand(shape, generator=generator)
    heading = turn * torch.arange(steps).float() + start_heading
    step = DT * speed.unsqueeze(-1) * torch.stack([heading.cos(), heading.sin()], dim=-1)
    world = 8 * torch.randn(windows, PEOPLE, 1, 2, generator=generator) + step.cumsum(dim=2)
    enter = torch.randint(0, steps + 2, (windows, PEOPLE, 1), generator=generator)
    enter = enter.clamp(max=steps - 1)
    leave = enter + torch.randint(1, steps + 1, (windows, PEOPLE, 1), generator=generator)
    enter[:, :TARGETS], leave[:, :TARGETS] = 0, steps
    time = torch.arange(steps)
    present = (time >= enter) & (time < leave)
    n = windows * TARGETS
    target = torch.arange(TARGETS).repeat(windows)  # (N,) each target's person
    window = torch.arange(windows).repeat_interleave(TARGETS)
    track = world[window, target]  # (N, 20, 2)
    origin = track[:, HISTORY - 1]
    last = track[:, HISTORY - 1] - track[:, HISTORY - 2]
    frame = torch.atan2(last[:, 1], last[:, 0])
    others = torch.stack(
        [torch.cat([torch.arange(t), torch.arange(t + 1, PEOPLE)]) for t in range(TARGETS)]
    )
    people = others[target]  # (N, 38) the other persons of each target's window
    local = to_frame(world[window.unsqueeze(1), people], origin, frame)
    valid = present[window.unsqueeze(1), people]
    ones = torch.ones(n, steps, dtype=torch.bool)
    own = to_frame(track, origin, frame)
    local, valid, kept = keep_nearest(
        own, ones, local * valid.unsqueeze(-1), valid, NEIGHBOURS, HISTORY
    )
    ids = torch.cat([target.unsqueeze(1), people.gather(1, kept)], dim=1)
    return AgentSamples(
        history=own[:, :HISTORY],
        history_valid=ones[:, :HISTORY],
        future=own[:, HISTORY:],
        future_valid=ones[:, HISTORY:],
        neighbours=local,
        neighbours_valid=valid,
        origin=origin,
        heading=frame,
        dt=DT,
        tokens=tuple(f"walker-{i}" for i in range(n)),
        scene=window,
        agent_keys=window.unsqueeze(1) * PEOPLE + ids,
    )


def trainer(
    full: bool, batch_size: int, data: object, fdcl_view: str = "online", bf16: bool = False
) -> Trainer:
    config = TrainConfig(
        epochs=8,
        batch_size=batch_size,
        bf16=bf16,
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
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=run.config.bf16):
        loss, _ = run._losses(_Batches(run.train)[indices])
    run.optimizer.zero_grad()
    loss.backward()
    run.optimizer.step()
    run.objective.step(0.5)


def throughputs(
    data: object, batch_size: int, repeats: int, fdcl_view: str = "online", bf16: bool = False
) -> tuple[float, float]:
    """Samples per second of full SAIL and of the plain predictor (or, with ``bf16``, of full
    SAIL under bfloat16 autocast and in float32), timed alternately."""
    full = trainer(True, batch_size, data, fdcl_view, bf16)
    baseline = trainer(bf16, batch_size, data, fdcl_view)  # float32 full SAIL, or plain
    for run in (full, baseline):  # pseudo-labels for FDCL, as after the warm-up
        if run.config.fdcl:
            efc = run.objective.efc
            efc.update(torch.randn(len(data), run.config.model.dim), torch.arange(len(data)))
            efc.recluster()
    generator = torch.Generator().manual_seed(1)
    batches: list[torch.Tensor] = []

    def indices() -> torch.Tensor:
        """The next batch of an epoch's order, as `Trainer.train_epoch` cuts it."""
        if not batches:
            order = data.scenes.order(generator, scene_targets=full.config.scene_targets)
            batches.extend(order.split(batch_size)[:-1])
        return batches.pop()

    ours, baseline = interleaved_medians(
        lambda: step(full, indices()), lambda: step(baseline, indices()), repeats=repeats
    )
    return batch_size / ours, batch_size / baseline


def view_pass(data: object, batch_size: int, repeats: int) -> tuple[float, float]:
    """Seconds of the view's embedding pass (forward and backward), reusing the original's
    surroundings and re-encoding them, timed alternately."""
    run = trainer(True, batch_size, data)
    batch = run.train.scenes.batch(torch.arange(batch_size))
    history = batch.history + 0.1  # a shifted view

    def embed(reuse: bool) -> None:
        output = run.model(batch)
        context = output.context if reuse else None
        view = run.model.embed(batch, history, batch.history_valid, context=context)
        view.sum().backward()

    return interleaved_medians(lambda: embed(True), lambda: embed(False), repeats=repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"on {cpu_name()}, torch {torch.__version__}", flush=True)
    data = prepare(pedestrians(2048 // TARGETS + 1, seed=0))
    for batch_size in args.batch_sizes:
        bf16, fp32 = throughputs(data, batch_size, args.repeats, bf16=True)
        print(
            f"SAIL training step, batch {batch_size} ({args.threads} threads): full SAIL, bf16 "
            f"autocast {bf16:.0f} samples/s | float32 {fp32:.0f} samples/s | time ratio "
            f"{fp32 / bf16:.2f} (below 1: bf16 is slower on this CPU)",
            flush=True,
        )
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
        f"online pass + view pass with backward, batch {size}: agent tokens reused "
        f"{1e3 * reused:.1f} ms | encoded again {1e3 * again:.1f} ms | time ratio "
        f"{again / reused:.2f}",
        flush=True,
    )


if __name__ == "__main__":
    main()
