"""What full SAIL adds to one training step of the real HiVT or QCNet: time and peak memory.

Run: ``python benchmarks/bench_predictor_overhead.py --predictor hivt`` (or ``qcnet``; it needs
``../shared/thirdparty`` and torch-geometric; the predictors are loaded as the tests load
them, with the compatibility steps applied at import time). One batch of ``--scenes``
synthetic scenes (``--agents`` vehicles each) from the predictor's own processing, at its
published size (HiVT-64; QCNet's Argoverse 2 configuration). Steps:

* **alone**: forward, the predictor's own loss, backward, Adam step;
* **full SAIL**: the same step with the Integrations page's recipe (attributes, the
  augmenter's view, the momentum copy's key, the second online pass, the objective's terms,
  the policy loss; HiVT's gated fusion) and the EMA update;
* **key view**: full SAIL with ``fdcl_view="key"`` (FDCL on the momentum key, no second
  online pass).

Time: medians of ``--repeats`` steps after warm-up, each configuration alternately with the
predictor alone; then the parts of a full-SAIL step on their own. Peak memory: each
configuration in a fresh process, the peak resident memory (``VmHWM``) of three steps above
the resident memory of the built model and batch. ``--out`` writes the Markdown tables (with
the CPU and the commit) and a bar chart of the parts beside them.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import torch
from _timing import commit, cpu_name, interleaved_medians, median_seconds

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "integrations"))

from longtail_contrast import (
    AttributeGuidedAugmenter,
    LongTailObjective,
    OutputCapture,
    agent_indices,
)
from longtail_contrast.attributes import AttributeNormalizer, flat_attributes

KINDS = {"alone": "alone", "full": "full SAIL", "key": "full SAIL, FDCL on the key"}


class Predictor(Protocol):
    """The recipe's lines for one predictor: how to build it, its own loss, the adapters,
    the embeddings and the ids."""

    name: str
    size: str

    def build(self, kind: str, scenes: int, agents: int) -> torch.nn.Module: ...
    def batch(self, scenes: int, agents: int) -> Any: ...
    def task(self, model: torch.nn.Module, data: Any) -> torch.Tensor: ...
    def raw_attributes(self, data: Any) -> torch.Tensor: ...
    def adapters(self, model: torch.nn.Module, data: Any) -> tuple[Any, ...]: ...
    def embedding(self, model: torch.nn.Module) -> torch.Tensor: ...
    def key(self, model: torch.nn.Module, view: Any) -> torch.Tensor: ...
    def online(self, model: torch.nn.Module, view: Any) -> torch.Tensor: ...
    def ids(self, model: torch.nn.Module, data: Any, valid: torch.Tensor) -> torch.Tensor: ...
    def fusion(self, model: torch.nn.Module) -> dict[str, torch.Tensor]: ...


def add_sail(model: torch.nn.Module, encoder: torch.nn.Module, dim: int, size: int,
             kind: str) -> None:  # fmt: skip
    """The init recipe's modules: the objective (before the capture), the augmenter and the
    normaliser."""
    model.objective = LongTailObjective(
        encoder, dim, size, fdcl_view="key" if kind == "key" else "online"
    )
    model.capture = OutputCapture(encoder)
    model.augmenter, model.normalizer = AttributeGuidedAugmenter(), AttributeNormalizer()


class HiVT:
    name, size = "HiVT", "HiVT-64 (its published Argoverse 1 size)"

    def __init__(self) -> None:
        from thirdparty import hivt

        self.real, self.module = hivt, hivt.load()
        self.h = hivt.HPARAMS["historical_steps"]

    def build(self, kind: str, scenes: int, agents: int) -> torch.nn.Module:
        from longtail_contrast.integrations.hivt import FusedDecoder

        model = self.real.build(self.module)
        if kind != "alone":
            add_sail(model, model.local_encoder, model.hparams.embed_dim, scenes * agents, kind)
            model.decoder = FusedDecoder(model.decoder, model.objective)
            model.fusion = OutputCapture(model.objective.attribute_heads)
        model.max_agents = agents
        return model

    def batch(self, scenes: int, agents: int) -> Any:
        folder = Path(tempfile.mkdtemp())
        return next(iter(self.real.loader(self.module, folder, 1, scenes, agents)))

    def task(self, model: torch.nn.Module, data: Any) -> torch.Tensor:
        return self.module.HiVT.training_step(model, data, 0)

    def raw_attributes(self, data: Any) -> torch.Tensor:
        seen = ~data["padding_mask"]
        return flat_attributes(data["positions"], seen, data.batch, history_steps=self.h, dt=0.1)

    def adapters(self, model: torch.nn.Module, data: Any) -> tuple[Any, ...]:
        from longtail_contrast.integrations.hivt import hivt_view

        seen, h = ~data["padding_mask"], self.h
        attributes = model.normalizer.transform(self.raw_attributes(data))
        augmented = model.augmenter(data["positions"][:, :h], seen[:, :h], attributes)
        return attributes, augmented, hivt_view(data, augmented, historical_steps=h), seen[:, h - 1]

    def embedding(self, model: torch.nn.Module) -> torch.Tensor:
        return model.capture.output

    def key(self, model: torch.nn.Module, view: Any) -> torch.Tensor:
        return model.objective.key(data=view)

    def online(self, model: torch.nn.Module, view: Any) -> torch.Tensor:
        return model.local_encoder(data=view)

    def ids(self, model: torch.nn.Module, data: Any, valid: torch.Tensor) -> torch.Tensor:
        return agent_indices(data.batch, data.seq_id, model.max_agents, valid)

    def fusion(self, model: torch.nn.Module) -> dict[str, torch.Tensor]:
        return {"attribute_values": model.fusion.output.values}


class QCNet:
    name, size = "QCNet", "QCNet at its published Argoverse 2 size"

    def __init__(self) -> None:
        from thirdparty import qcnet

        self.real, self.module = qcnet, qcnet.load()
        self.h = qcnet.HISTORICAL

    def build(self, kind: str, scenes: int, agents: int) -> torch.nn.Module:
        model = self.module.QCNet(**self.real.HPARAMS)
        if kind != "alone":
            add_sail(model, model.encoder, model.hparams.hidden_dim, scenes * agents, kind)
        model.max_agents = agents
        return model

    def batch(self, scenes: int, agents: int) -> Any:
        return next(iter(self.real.loader(self.module, 1, scenes, agents)))

    def task(self, model: torch.nn.Module, data: Any) -> torch.Tensor:
        return self.module.QCNet.training_step(model, data, 0)

    def raw_attributes(self, data: Any) -> torch.Tensor:
        agent = data["agent"]
        return flat_attributes(agent["position"][..., :2], agent["valid_mask"], agent["batch"],
                               history_steps=self.h, dt=0.1)  # fmt: skip

    def adapters(self, model: torch.nn.Module, data: Any) -> tuple[Any, ...]:
        from longtail_contrast.integrations.qcnet import qcnet_view

        agent, h = data["agent"], self.h
        position, seen = agent["position"][..., :2], agent["valid_mask"]
        attributes = model.normalizer.transform(self.raw_attributes(data))
        augmented = model.augmenter(position[:, :h], seen[:, :h], attributes)
        return (
            attributes,
            augmented,
            qcnet_view(data, augmented, historical_steps=h),
            seen[:, h - 1],
        )

    def embedding(self, model: torch.nn.Module) -> torch.Tensor:
        return model.capture.output["x_a"][:, -1]

    def key(self, model: torch.nn.Module, view: Any) -> torch.Tensor:
        return model.objective.key(view)["x_a"][:, -1]

    def online(self, model: torch.nn.Module, view: Any) -> torch.Tensor:
        return model.encoder(view)["x_a"][:, -1]

    def ids(self, model: torch.nn.Module, data: Any, valid: torch.Tensor) -> torch.Tensor:
        return agent_indices(data["agent"]["batch"], data["scene_index"], model.max_agents, valid)

    def fusion(self, model: torch.nn.Module) -> dict[str, torch.Tensor]:
        return {}  # QCNet builds its mode queries inside its decoder: no gated fusion


PREDICTORS: dict[str, Callable[[], Predictor]] = {"hivt": HiVT, "qcnet": QCNet}


def sail_loss(p: Predictor, model: torch.nn.Module, data: Any) -> torch.Tensor:
    """The predictor's loss plus the recipe's terms and the augmenter's policy loss."""
    loss = p.task(model, data)
    attributes, augmented, view, valid = p.adapters(model, data)
    embedding, key = p.embedding(model), p.key(model, view)
    inputs = {"key": key, "attributes": attributes, "valid": valid, **p.fusion(model)}
    second = key
    if model.objective.fdcl_view == "online":
        second = inputs["view"] = p.online(model, view)
    terms = model.objective(embedding, p.ids(model, data, valid), **inputs)
    reward = 1 - torch.cosine_similarity(embedding, second, dim=1).detach()
    return loss + terms["loss"] + model.augmenter.policy_loss(augmented, reward, valid=valid)


def train_step(p: Predictor, model: torch.nn.Module, optimizer: Any, batch: Any) -> None:
    data = batch.clone()
    sail = hasattr(model, "objective")
    loss = sail_loss(p, model, data) if sail else p.task(model, data)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    if sail:
        model.objective.step(0.5)


def prepared(p: Predictor, kind: str, args: argparse.Namespace) -> tuple[Any, ...]:
    """(model, its optimiser, the batch), the normaliser fitted on the batch."""
    torch.manual_seed(0)
    batch = p.batch(args.scenes, args.agents)
    model = p.build(kind, args.scenes, args.agents)
    if kind != "alone":
        model.normalizer.fit(p.raw_attributes(batch))
    return model, torch.optim.Adam(model.parameters(), lr=5e-4), batch


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def peak_memory(p: Predictor, kind: str, args: argparse.Namespace) -> None:
    """(In a fresh process) print the peak resident MiB of three steps above the built
    model's, and the MiB of the momentum copy's parameters."""
    model, optimizer, batch = prepared(p, kind, args)
    Path("/proc/self/clear_refs").write_text("5")  # the peak so far (the build's) forgotten
    before = _status_kib("VmRSS")
    for _ in range(3):
        train_step(p, model, optimizer, batch)
    copy = 0
    if kind != "alone":
        copy = sum(
            t.numel() * t.element_size() for t in model.objective.key_encoder.state_dict().values()
        )
    print(f"{(_status_kib('VmHWM') - before) / 1024:.1f} {copy / 2**20:.2f}")


def measured_memory(kind: str, args: argparse.Namespace) -> tuple[float, float]:
    command = [sys.executable, __file__, "--predictor", args.predictor, "--memory-of", kind,
               "--scenes", str(args.scenes), "--agents", str(args.agents),
               "--threads", str(args.threads)]  # fmt: skip
    out = subprocess.run(command, capture_output=True, text=True, check=True).stdout.split()
    return float(out[-2]), float(out[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predictor", choices=sorted(PREDICTORS), default="hivt")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scenes", type=int, default=32, help="HiVT's batch size: 32")
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None, help="write the tables here (.md)")
    parser.add_argument("--memory-of", choices=sorted(KINDS), default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")  # the predictors log without a trainer, warn on build
    torch.set_num_threads(args.threads)
    p = PREDICTORS[args.predictor]()
    if args.memory_of is not None:
        peak_memory(p, args.memory_of, args)
        return
    setups = {kind: prepared(p, kind, args) for kind in KINDS}

    def step(kind: str) -> Callable[[], None]:
        model, optimizer, batch = setups[kind]
        return lambda: train_step(p, model, optimizer, batch)

    print(f"{p.size}, {args.scenes} scenes x {args.agents} agents, {args.threads} threads")
    times, memory = {}, {}  # kind → (its median, the median of the steps alone beside it)
    for kind in ("full", "key"):
        ours, alone = interleaved_medians(step(kind), step("alone"), repeats=args.repeats)
        times[kind] = (ours, alone)
        print(f"training step: {KINDS[kind]} {1e3 * ours:.0f} ms | alone "
              f"{1e3 * alone:.0f} ms | ratio {ours / alone:.2f}", flush=True)  # fmt: skip
    alones = [alone for _, alone in times.values()]
    times["alone"] = (sum(alones) / len(alones),) * 2
    for kind in KINDS:
        memory[kind] = measured_memory(kind, args)
        print(f"peak memory of a step: {KINDS[kind]} {memory[kind][0]:.0f} MiB", flush=True)

    model, _, batch = setups["full"]
    data = batch.clone()
    p.task(model, data)  # fills the captures
    attributes, _, view, valid = p.adapters(model, data)
    embedding = p.embedding(model).detach().requires_grad_()
    key, second = p.key(model, view), p.online(model, view).detach()
    extra = {k: v.detach() for k, v in p.fusion(model).items()}
    ids = p.ids(model, data, valid)

    def terms() -> None:
        out = model.objective(embedding, ids, key=key, view=second, attributes=attributes,
                              valid=valid, **extra)  # fmt: skip
        out["loss"].backward()

    parts = {
        "the momentum copy's pass (`objective.key`, no grad)": lambda: p.key(model, view),
        "the view's online pass, forward and backward": lambda: (
            p.online(model, view).sum().backward()
        ),
        "the library's terms ($L_{attr}$, AMCL, FDCL), forward and backward": terms,
        "the EMA step": lambda: model.objective.step(0.5),
        "the adapters (attributes, the augmenter, the view)": lambda: p.adapters(model, data),
    }
    part_times = {}
    for label, fn in parts.items():
        part_times[label] = median_seconds(fn, repeats=args.repeats)
        print(f"  {label}: {1e3 * part_times[label]:.1f} ms", flush=True)
    if args.out is not None:
        write(args, p, times, memory, part_times)


def write(args: argparse.Namespace, p: Predictor, times: dict[str, tuple[float, float]],
          memory: dict[str, tuple[float, float]], parts: dict[str, float]) -> None:  # fmt: skip
    """The Markdown tables at ``args.out`` and the bar chart of the parts beside it."""
    alone, (alone_memory, _) = times["alone"][0], memory["alone"]
    lines = [
        f"{p.size}, one batch of {args.scenes} synthetic scenes × {args.agents} vehicles; "
        f"{args.threads} threads, medians of {args.repeats} steps, each configuration "
        f"alternately with {p.name} alone (its row: the mean of those medians; each ratio "
        f"against the steps beside it); {cpu_name()}; commit "
        f"`{commit()}` (`benchmarks/bench_predictor_overhead.py --predictor {args.predictor}`).",
        "",
        f"| Step | Time | vs {p.name} alone | Peak memory of a step | vs {p.name} alone |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for kind, label in KINDS.items():
        label = f"{p.name} alone" if kind == "alone" else label
        (t, beside), (peak, _) = times[kind], memory[kind]
        lines.append(f"| {label} | {1e3 * t:,.0f} ms | {t / beside:.2f}× | {peak:,.0f} MiB | "
                     f"{peak / alone_memory:.2f}× |")  # fmt: skip
    lines += [
        "",
        f"The momentum copy's parameters and buffers: {memory['full'][1]:,.1f} MiB.",
        "",
        f"| Part of a full-SAIL step | Time | Share of {p.name}'s step alone |",
        "| --- | ---: | ---: |",
    ]
    for label, t in parts.items():
        lines.append(f"| {label} | {1e3 * t:,.1f} ms | {100 * t / alone:.1f} % |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7.5, 2.8))
    labels = [f"{p.name} alone", *(label.split(" (")[0] for label in parts)]
    values = [1e3 * alone, *(1e3 * t for t in parts.values())]
    axis.barh(range(len(values)), values, color=["grey"] + ["C0"] * len(parts))
    axis.set_yticks(range(len(values)), [label.replace("$", "") for label in labels], fontsize=8)
    axis.invert_yaxis()
    axis.set_xlabel("ms per step")
    axis.set_title(f"{p.name}: one training step, and what full SAIL adds to it", fontsize=10)
    figure.tight_layout()
    figure.savefig(args.out.with_suffix(".png"), dpi=120)
    plt.close(figure)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
