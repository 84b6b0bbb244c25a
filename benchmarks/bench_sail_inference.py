"""Inference latency of the reference SAIL predictor for one scene of 12 agents.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_sail_inference.py``). The scene is
nuScenes-shaped: 12 vehicles, each predicted with the other 11 as neighbours (2 s of history at
2 Hz, 5 steps), the same 64 lane nodes around each, K = 25 modes over 12 future steps (6 s),
D = 32 — the paper's nuScenes model. Its agents and lane nodes are encoded once for the scene
(`data.scenes.Scenes`, built once before the timing, as a data pipeline would);
``SAILPredictor.predict`` runs in eval mode without gradients.

Two lines (medians of ``--repeats`` alternating runs after warm-up, torch on ``--threads``):

* the bare predictor, loaded from a checkpoint's weights with none of the training-only modules
  built, against the 18 ms the paper reports on an RTX 3090 (the goal here, on a CPU);
* the same call on the predictor of a full `Trainer` (momentum encoder, filled AMCL queue,
  FDCL, EFC bank, augmenter all attached), against the bare one: they add nothing to inference.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from _timing import cpu_name, interleaved_medians, report

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's examples/

from examples.sail.data.prepared import prepare
from examples.sail.data.samples import AgentSamples, LaneGraph
from examples.sail.model.predictor import SAILConfig, SAILPredictor
from examples.sail.training.config import TrainConfig
from examples.sail.training.trainer import Trainer

AGENTS, HISTORY, FUTURE, LANE_NODES, DT = 12, 5, 12, 64, 0.5
PAPER_MS = 18.0


def scene(seed: int) -> AgentSamples:
    """12 vehicles on three lanes, each in its own agent frame, with 64 lane nodes each."""
    generator = torch.Generator().manual_seed(seed)
    lane = torch.randint(0, 3, (AGENTS,), generator=generator).float()
    x0 = 60 * torch.rand(AGENTS, generator=generator)
    speed = 5 + 10 * torch.rand(AGENTS, generator=generator)
    time = DT * torch.arange(-HISTORY + 1, FUTURE + 1).float()
    world = torch.stack(
        [x0[:, None] + speed[:, None] * time, (3.5 * lane)[:, None].expand(-1, len(time))], -1
    )  # (12, 17, 2), heading +x
    origin = world[:, HISTORY - 1]
    local = world.unsqueeze(0) - origin.view(AGENTS, 1, 1, 2)  # (12 targets, 12 agents, 17, 2)
    others = torch.stack([torch.cat([local[i, :i], local[i, i + 1 :]]) for i in range(AGENTS)])
    track = torch.stack([local[i, i] for i in range(AGENTS)])
    nodes_x = torch.linspace(-40, 80, LANE_NODES // 4).repeat(4)
    nodes_y = 3.5 * torch.arange(4).repeat_interleave(LANE_NODES // 4).float() - 1.75
    nodes = torch.stack(
        [nodes_x, nodes_y, torch.ones(LANE_NODES), torch.zeros(LANE_NODES)], -1
    ).expand(AGENTS, -1, -1) - torch.cat([origin, torch.zeros(AGENTS, 2)], -1).unsqueeze(1)
    chain = torch.zeros(LANE_NODES, LANE_NODES, dtype=torch.bool)
    steps = torch.arange(LANE_NODES - 1)
    chain[steps, steps + 1] = chain[steps + 1, steps] = (steps + 1) % (LANE_NODES // 4) != 0
    lanes = LaneGraph(
        nodes.contiguous(),
        chain.expand(AGENTS, -1, -1).contiguous(),
        torch.ones(AGENTS, LANE_NODES, dtype=torch.bool),
        torch.arange(LANE_NODES).expand(AGENTS, -1).contiguous(),  # the same nodes for all
    )
    ids = torch.arange(AGENTS)
    keys = torch.stack([torch.cat([ids[i : i + 1], ids[:i], ids[i + 1 :]]) for i in ids])
    ones = torch.ones
    return AgentSamples(
        track[:, :HISTORY],
        ones(AGENTS, HISTORY, dtype=torch.bool),
        track[:, HISTORY:],
        ones(AGENTS, FUTURE, dtype=torch.bool),
        others,
        ones(AGENTS, AGENTS - 1, HISTORY + FUTURE, dtype=torch.bool),
        origin,
        torch.zeros(AGENTS),
        DT,
        tuple(f"agent-{i}" for i in range(AGENTS)),
        lanes,
        scene=torch.zeros(AGENTS, dtype=torch.long),
        agent_keys=keys,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=60)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"on {cpu_name()}, torch {torch.__version__}", flush=True)
    samples = scene(0)
    model_config = SAILConfig(num_modes=25, history_steps=HISTORY, future_steps=FUTURE)
    config = TrainConfig(epochs=2, queue_size=4096, model=model_config)
    data = prepare(samples)
    trainer = Trainer(config, data)
    for _ in range(4096 // AGENTS + 1):  # fill the AMCL queue and the EFC bank
        trainer.objective.amcl.queue.enqueue(
            torch.randn(AGENTS, model_config.dim), torch.arange(AGENTS)
        )
    trainer.objective.efc.update(torch.randn(AGENTS, model_config.dim), torch.arange(AGENTS))
    bare = SAILPredictor(model_config)
    bare.load_state_dict(trainer.model.state_dict())
    for model in (bare, trainer.model):
        model.eval()
    batch = data.scenes.batch()
    assert batch.agents.shape[0] == AGENTS and batch.lanes.nodes == LANE_NODES
    assert torch.equal(bare.predict(batch)[0], trainer.model.predict(batch)[0])

    def predict_bare() -> object:
        return bare.predict(batch)

    def predict_attached() -> object:
        return trainer.model.predict(batch)

    ours, attached = interleaved_medians(predict_bare, predict_attached, repeats=args.repeats)
    name = f"SAIL inference, 12 agents, K=25 ({args.threads} threads)"
    print(
        f"{name}: ours {ours * 1e3:.2f} ms | paper (RTX 3090) {PAPER_MS:.2f} ms | "
        f"ratio {ours * 1e3 / PAPER_MS:.3f} (bar <= 1.0)",
        flush=True,
    )
    report(
        "SAIL inference, bare predictor vs inside a full Trainer",
        ours,
        attached,
        "with training-only modules attached",
        "~1.0",
    )


if __name__ == "__main__":
    main()
