"""What full SAIL adds to one training step of the real HiVT, and where the time goes.

Run: ``python benchmarks/bench_hivt_overhead.py`` (it needs ``../shared/thirdparty/HiVT`` and
torch-geometric; HiVT is loaded as the tests load it, with the compatibility steps applied at
import time). One batch of ``--scenes`` synthetic Argoverse 1 scenes (``--agents`` vehicles
each) from HiVT's own processing; HiVT-64 at its published size. Timed alternately, medians of
``--repeats`` steps after warm-up:

* **HiVT alone**: forward, HiVT's loss, backward, Adam step;
* **full SAIL**: the same step with the Integrations page's HiVT recipe (attributes, the
  augmenter's view, the momentum copy's key, the second online pass, the objective's terms,
  the policy loss, gated fusion) and the EMA update;
* **key view**: full SAIL with ``fdcl_view="key"`` (FDCL on the momentum key, no second
  online pass).

Then the parts of a full-SAIL step on their own: the momentum copy's pass, the view's online
pass (forward and backward), the library's terms (forward and backward on fixed inputs), the
EMA step, and the adapters (attributes, augmenter, view).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import torch
from _timing import interleaved_medians, median_seconds

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the HiVT loader

from thirdparty import hivt as real

from longtail_contrast import (
    AttributeGuidedAugmenter,
    LongTailObjective,
    OutputCapture,
    agent_indices,
)
from longtail_contrast.attributes import AttributeNormalizer, flat_attributes
from longtail_contrast.integrations.hivt import FusedDecoder, hivt_view

HIVT = real.load()
H = real.HPARAMS["historical_steps"]


class WithSAIL(HIVT.HiVT):
    """HiVT with the Integrations recipe's additions (the recipe's lines, as methods)."""

    def __init__(self, scenes: int, max_agents: int, fdcl_view: str, **hparams: object) -> None:
        super().__init__(**hparams)
        self.max_agents = max_agents
        self.objective = LongTailObjective(
            self.local_encoder, hparams["embed_dim"], scenes * max_agents, fdcl_view=fdcl_view
        )
        self.capture = OutputCapture(self.local_encoder)
        self.augmenter, self.normalizer = AttributeGuidedAugmenter(), AttributeNormalizer()
        self.decoder = FusedDecoder(self.decoder, self.objective)
        self.fusion = OutputCapture(self.objective.attribute_head)

    def adapters(self, data: object) -> tuple[object, ...]:
        seen = ~data["padding_mask"]
        raw = flat_attributes(data["positions"], seen, data.batch, history_steps=H, dt=0.1)
        attributes = self.normalizer.transform(raw)
        augmented = self.augmenter(data["positions"][:, :H], seen[:, :H], attributes)
        view, valid = hivt_view(data, augmented, historical_steps=H), seen[:, H - 1]
        return attributes, augmented, view, valid

    def sail_step(self, data: object) -> torch.Tensor:
        loss = HIVT.HiVT.training_step(self, data, 0)
        attributes, augmented, view, valid = self.adapters(data)
        ids = agent_indices(data.batch, data.seq_id, self.max_agents, valid)
        embedding, key = self.capture.output, self.objective.key(data=view)
        inputs = {"key": key, "attributes": attributes, "valid": valid,
                  "attribute_values": self.fusion.output.values}  # fmt: skip
        if self.objective.fdcl_view == "online":
            second = inputs["view"] = self.local_encoder(data=view)
        else:
            second = key
        terms = self.objective(embedding, ids, **inputs)
        reward = 1 - torch.cosine_similarity(embedding, second, dim=1).detach()
        return loss + terms["loss"] + self.augmenter.policy_loss(augmented, reward, valid=valid)


def train_step(model: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: object) -> None:
    data = batch.clone()
    if isinstance(model, WithSAIL):
        loss = model.sail_step(data)
    else:
        loss = HIVT.HiVT.training_step(model, data, 0)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    if isinstance(model, WithSAIL):
        model.objective.step(0.5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--scenes", type=int, default=32, help="HiVT's batch size: 32")
    parser.add_argument("--agents", type=int, default=20)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")  # HiVT logs without a trainer; its layers warn on build
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    loader = real.loader(HIVT, Path(tempfile.mkdtemp()), 1, args.scenes, args.agents)
    batch = next(iter(loader))
    models = {
        "hivt": real.build(HIVT),
        "full": real.build(HIVT, lambda **hp: WithSAIL(args.scenes, args.agents, "online", **hp)),
        "key": real.build(HIVT, lambda **hp: WithSAIL(args.scenes, args.agents, "key", **hp)),
    }
    for name in ("full", "key"):
        models[name].normalizer.fit(flat_attributes(
            batch["positions"], ~batch["padding_mask"], batch.batch, history_steps=H, dt=0.1
        ))  # fmt: skip
    optimizers = {n: torch.optim.Adam(m.parameters(), lr=5e-4) for n, m in models.items()}

    def step(name: str) -> object:
        return lambda: train_step(models[name], optimizers[name], batch)

    print(f"real HiVT-64, {args.scenes} scenes x {args.agents} agents, {args.threads} threads")
    for name, label in (("full", "full SAIL"), ("key", "full SAIL, FDCL on the key")):
        ours, alone = interleaved_medians(step(name), step("hivt"), repeats=args.repeats)
        print(f"training step: {label} {1e3 * ours:.0f} ms | HiVT alone {1e3 * alone:.0f} ms "
              f"| time ratio {ours / alone:.2f}", flush=True)  # fmt: skip

    # the parts of a full-SAIL step, one at a time
    model = models["full"]
    data = batch.clone()
    HIVT.HiVT.training_step(model, data, 0)  # sets rotate_mat, fills the captures
    attributes, _, view, valid = model.adapters(data)
    ids = agent_indices(data.batch, data.seq_id, args.agents, valid)
    embedding = model.capture.output.detach().requires_grad_()
    key = model.objective.key(data=view)
    second = model.local_encoder(data=view).detach()
    values = model.fusion.output.values.detach()

    def terms() -> None:
        out = model.objective(embedding, ids, key=key, view=second, attributes=attributes,
                              attribute_values=values, valid=valid)  # fmt: skip
        out["loss"].backward()

    parts = {
        "momentum copy's pass (key)": lambda: model.objective.key(data=view),
        "view's online pass, forward + backward": lambda: (
            model.local_encoder(data=view).sum().backward()
        ),
        "the library's terms, forward + backward": terms,
        "EMA step": lambda: model.objective.step(0.5),
        "adapters (attributes, augmenter, view)": lambda: model.adapters(data),
    }
    for label, fn in parts.items():
        print(f"  {label}: {1e3 * median_seconds(fn, repeats=args.repeats):.1f} ms", flush=True)


if __name__ == "__main__":
    main()
