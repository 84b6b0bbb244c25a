"""The code blocks of docs/integrations.md, executed verbatim on models built like HiVT and QCNet
(flat agents, a PyG-style ``batch`` vector, padding/validity masks), so the docs cannot rot."""

from __future__ import annotations

import copy
import re
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

from longtail_contrast import (
    LongTailObjective,
)
from longtail_contrast.integrations.hivt import FusedDecoder

pytestmark = pytest.mark.slow

DOCS = Path(__file__).resolve().parents[2] / "docs" / "integrations.md"
D, MAX_AGENTS, SCENES = 8, 6, 10


def recipes() -> dict[str, str]:
    """Name → code of every ``<!-- recipe: NAME -->`` block of the page."""
    text = DOCS.read_text()
    found = re.findall(r"<!-- recipe: ([\w-]+) -->\n```python\n(.*?)```", text, re.S)
    return {name: code for name, code in found}


IMPORT_BLOCKS = ("imports", "hivt-imports", "qcnet-imports")


def run(name: str, namespace: dict[str, object]) -> dict[str, object]:
    """Execute the page's block ``name`` in ``namespace``, after the page's import blocks
    (so that every name a block uses is imported or defined by a block, or given here)."""
    found = recipes()
    for block in (*IMPORT_BLOCKS, name):
        exec(compile(found[block], f"docs/integrations.md:{block}", "exec"), namespace)
    return namespace


def test_every_recipe_is_short_and_found() -> None:
    found = recipes()
    wanted = {"lightning", "hivt-size", "hivt-build", "hivt-init", "hivt-fit", "hivt-step",
              "hivt-terms", "hivt-pretrained", "qcnet-size", "qcnet-build", "qcnet-init",
              "qcnet-fit", "qcnet-step", "qcnet-terms", "loop-setup", "lightning-pl",
              *IMPORT_BLOCKS}  # fmt: skip
    assert wanted | {"loop"} <= set(found)
    assert all(len(code.strip().splitlines()) <= 10 for code in found.values())


# ------------------------------------------------------------------------------- HiVT-like


class TemporalData:
    """What HiVT's ``training_step`` reads: ``x``, ``y``, ``padding_mask``, ``batch``,
    ``seq_id``, ``rotate_angles``, item access and ``clone``."""

    def __init__(self, **fields: torch.Tensor) -> None:
        self.__dict__.update(fields)

    def __getitem__(self, key: str) -> torch.Tensor:
        return self.__dict__[key]

    def __setitem__(self, key: str, value: torch.Tensor) -> None:
        self.__dict__[key] = value

    def clone(self) -> TemporalData:
        return TemporalData(**{k: v.clone() for k, v in self.__dict__.items()})


class LocalEncoder(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(40, D), nn.Tanh(), nn.Linear(D, D))

    def forward(self, data: TemporalData) -> torch.Tensor:
        x = torch.bmm(data.x, data["rotate_mat"])  # HiVT encodes in each agent's rotated frame
        return self.mlp(x.flatten(1))


class MLPDecoder(nn.Module):
    """HiVT's decoder signature: ``(local_embed (N, D), global_embed (F, N, D))`` → modes."""

    def __init__(self) -> None:
        super().__init__()
        self.out = nn.Linear(D, 60)

    def forward(self, local_embed: torch.Tensor, global_embed: torch.Tensor) -> torch.Tensor:
        return self.out(global_embed + local_embed)  # (F, N, 60)


class ToyHiVT(nn.Module):
    """HiVT's structure: forward rotates ``data.y`` in place, then local encoder → global
    mode features ``(F, N, D)`` → decoder."""

    historical_steps = 20

    def __init__(self) -> None:
        super().__init__()
        self.local_encoder = LocalEncoder()
        self.modes = nn.Parameter(torch.randn(3, 1, D))
        self.decoder = MLPDecoder()
        self.hparams = SimpleNamespace(num_sequences=SCENES, max_agents=MAX_AGENTS)
        run("hivt-init", {"self": self, "embed_dim": D})

    def forward(self, data: TemporalData) -> torch.Tensor:
        cos, sin = torch.cos(data["rotate_angles"]), torch.sin(data["rotate_angles"])
        rotate = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
        data.y = torch.bmm(data.y, rotate)
        data["rotate_mat"] = rotate
        local_embed = self.local_encoder(data=data)
        y_hat = self.decoder(local_embed=local_embed, global_embed=self.modes + local_embed)
        return y_hat.mean(dim=0).view(-1, 30, 2)

    def training_step(self, data: TemporalData, batch_idx: int) -> dict[str, object]:
        y_hat = self(data)
        reg_mask = ~data["padding_mask"][:, self.historical_steps :]
        loss = ((y_hat - data.y).norm(dim=-1) * reg_mask).sum() / reg_mask.sum().clamp(min=1)
        return run("hivt-terms", run("hivt-step", {"self": self, "data": data, "loss": loss}))


def hivt_batches(count: int = 4) -> list[tuple[TemporalData, torch.Tensor]]:
    generator = torch.Generator().manual_seed(0)
    batches = []
    for b in range(count):
        agents = torch.randint(2, MAX_AGENTS + 1, (3,), generator=generator)
        n = int(agents.sum())
        padding = torch.rand(n, 50, generator=generator) < 0.1
        y = torch.randn(n, 30, 2, generator=generator)
        positions = torch.randn(n, 1, 2, generator=generator) * 10 + torch.randn(
            n, 1, 2, generator=generator
        ) * torch.arange(50.0).view(1, -1, 1)
        data = TemporalData(
            x=torch.randn(n, 20, 2, generator=generator),
            y=y.clone(),
            positions=positions * ~padding.unsqueeze(-1),
            bos_mask=torch.zeros(n, 20, dtype=torch.bool),
            padding_mask=padding,
            batch=torch.repeat_interleave(torch.arange(3), agents),
            seq_id=torch.tensor([3 * b % SCENES, (3 * b + 1) % SCENES, (3 * b + 2) % SCENES]),
            rotate_angles=torch.rand(n, generator=generator) * 6,
        )
        batches.append((data, y))
    return batches


def test_hivt_recipe_trains_and_keeps_its_assumptions() -> None:
    torch.manual_seed(0)
    model = ToyHiVT()
    assert not model.objective.key_encoder.target._forward_hooks  # built before the hook
    model.objective.efc.warmup_epochs, model.objective.efc.recluster_every = 1, 1
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    batches = hivt_batches()
    run("hivt-fit", {"model": model, "train_loader": [data for data, _ in batches]})
    assert bool(model.normalizer.fitted)
    for epoch in range(2):
        for step, (data, y) in enumerate(batches):
            data = data.clone()
            out = model.training_step(data, step)
            # forward rotated data.y once, the recipe never again
            rotated = torch.bmm(y, data["rotate_mat"])
            torch.testing.assert_close(data.y, rotated)
            assert set(out["terms"]) == {"attr", "amcl", "fdcl", "loss"}
            assert torch.isfinite(out["loss"])
            optimizer.zero_grad()
            out["loss"].backward()
            optimizer.step()
            model.objective.step(epoch + (step + 1) / len(batches))
        model.objective.on_epoch_end(epoch + 1)
    objective = model.objective
    assert objective.efc.num_clusterings == 2 and len(objective.amcl.queue) > 0
    # the hook captured the first view's embedding (the view's pass came after it), and the
    # agents absent now got no id
    data = batches[0][0].clone()
    out = model.training_step(data, 0)
    torch.testing.assert_close(out["embedding"], model.local_encoder(data=data))
    assert not torch.allclose(out["embedding"], model.local_encoder(data=out["view"]))
    assert ((out["ids"] >= 0) == out["valid"]).all()
    survives_copies(model, lambda m: m.local_encoder(data=data), lambda out: out)


def survives_copies(model: nn.Module, forward, embedding) -> None:
    """After a step: deep copies and whole-model saves work, and each copy's capture records
    the copy's own outputs, never the original's."""
    import io

    twin = copy.deepcopy(model)
    buffer = io.BytesIO()
    torch.save(model, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=False)
    held = model.capture.output
    for other in (twin, loaded):
        assert other.capture is not model.capture and other.capture.output is None
        with torch.no_grad():
            for parameter in other.parameters():
                parameter.add_(1.0)
        out = forward(other)
        assert other.capture.output is out and model.capture.output is held
        assert not torch.allclose(embedding(out), embedding(held))


# ------------------------------------------------------------------------------ QCNet-like


class HeteroData(dict):
    """What QCNet's ``training_step`` reads: nested item access and ``clone``."""

    def clone(self) -> HeteroData:
        return copy.deepcopy(self)


class QCNetEncoder(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.step = nn.Linear(3, D)
        self.mix = nn.GRU(D, D, batch_first=True)

    def forward(self, data: HeteroData) -> dict[str, torch.Tensor]:
        agent = data["agent"]
        features = torch.cat([agent["position"], agent["valid_mask"][..., None].float()], -1)
        x_a, _ = self.mix(self.step(features[:, :10]))
        return {"x_a": x_a, "x_pl": torch.zeros(0, D)}


class ToyQCNet(nn.Module):
    num_historical_steps = 10

    def __init__(self) -> None:
        super().__init__()
        self.encoder = QCNetEncoder()
        self.decoder = nn.Linear(D, 12)
        self.hparams = SimpleNamespace(num_scenarios=SCENES, max_agents=MAX_AGENTS)
        run("qcnet-init", {"self": self, "hidden_dim": D})

    def forward(self, data: HeteroData) -> torch.Tensor:
        scene_enc = self.encoder(data)
        return self.decoder(scene_enc["x_a"][:, -1]).view(-1, 6, 2)

    def training_step(self, data: HeteroData, batch_idx: int) -> dict[str, object]:
        reg_mask = data["agent"]["predict_mask"][:, self.num_historical_steps :]
        pred = self(data)
        target = data["agent"]["target"]
        loss = ((pred - target).norm(dim=-1) * reg_mask).sum() / reg_mask.sum().clamp(min=1)
        return run("qcnet-terms", run("qcnet-step", {"self": self, "data": data, "loss": loss}))


def qcnet_batch(seed: int) -> HeteroData:
    generator = torch.Generator().manual_seed(seed)
    agents = torch.randint(2, MAX_AGENTS + 1, (2,), generator=generator)
    n = int(agents.sum())
    valid = torch.rand(n, 16, generator=generator) > 0.15
    return HeteroData(
        agent={
            "position": torch.randn(n, 16, 2, generator=generator) * valid[..., None],
            "velocity": torch.randn(n, 16, 2, generator=generator),
            "heading": torch.rand(n, 16, generator=generator) * 6,
            "valid_mask": valid,
            "predict_mask": valid.clone(),
            "target": torch.randn(n, 6, 2, generator=generator),
            "batch": torch.repeat_interleave(torch.arange(2), agents),
        },
        scene_index=torch.tensor([seed % SCENES, (seed + 5) % SCENES]),
    )


def test_qcnet_recipe_runs_with_all_agents_invalid_too() -> None:
    torch.manual_seed(0)
    model = ToyQCNet()
    assert not model.objective.key_encoder.target._forward_hooks
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    run("qcnet-fit", {"model": model, "train_loader": [qcnet_batch(s) for s in range(4)]})
    for step in range(4):
        out = model.training_step(qcnet_batch(step), step)
        assert torch.isfinite(out["loss"])
        optimizer.zero_grad()
        out["loss"].backward()
        optimizer.step()
        model.objective.step((step + 1) / 4)
    # a batch in which no agent is present now: the terms are connected zeros (DDP-safe)
    data = qcnet_batch(9)
    data["agent"]["valid_mask"][:, model.num_historical_steps - 1] = False
    out = model.training_step(data, 0)
    assert float(out["terms"]["amcl"].detach()) == 0.0
    out["loss"].backward()
    assert all(p.grad is not None for p in model.encoder.parameters())
    survives_copies(model, lambda m: m.encoder(data), lambda out: out["x_a"])


# ------------------------------------------------------------------------------ plain loop


def test_the_plain_loop() -> None:
    torch.manual_seed(0)
    encoder = nn.Sequential(nn.Linear(8, D), nn.Tanh(), nn.Linear(D, D))
    decoder = nn.Linear(D, 12)
    model = nn.ModuleDict({"encoder": encoder, "decoder": decoder})
    track = torch.randn(64, 1, 2) * torch.arange(10).float().view(1, -1, 1)
    dataset = TensorDataset(track[:, :4].flatten(1), track[:, 4:].flatten(1), torch.arange(64))
    namespace = run(
        "loop-setup",
        {"encoder": encoder, "DIM": D, "dataset": dataset, "model": model},
    )  # fmt: skip
    namespace["objective"].efc.warmup_epochs, namespace["objective"].efc.recluster_every = 1, 1
    namespace |= {
        "EPOCHS": 2,
        "loader": DataLoader(dataset, batch_size=16),
        "augment": lambda history: history + 0.05 * torch.randn_like(history),
        "task_loss": lambda prediction, future: (prediction - future).square().mean(),
        "decoder": decoder,
    }
    run("loop", namespace)
    objective = namespace["objective"]
    assert objective.efc.num_clusterings == 2
    assert torch.isfinite(namespace["loss"])
    assert len(objective.amcl.queue) == 128  # every key of both epochs (the queue holds 4096)


# ------------------------------------------------------------------------------- Lightning


def test_the_lightning_recipe(tmp_path: Path) -> None:
    pl = pytest.importorskip("lightning.pytorch")
    from test_lightning import ToyPredictor, loader

    model = ToyPredictor(96)
    options = {"accelerator": "cpu", "devices": 1, "logger": False, "enable_checkpointing": False,
               "enable_progress_bar": False, "enable_model_summary": False,
               "default_root_dir": tmp_path}  # fmt: skip
    namespace = {"Trainer": pl.Trainer, "EPOCHS": 2, "model": model, "train_loader": loader(),
                 "trainer_options": options}  # fmt: skip
    run("lightning", namespace)
    assert model.objective.efc.num_clusterings == 2


def test_gated_fusion_needs_attribute_heads() -> None:
    objective = LongTailObjective(nn.Linear(2, D), D, 10, attribute_heads=False)
    with pytest.raises(ValueError, match="gated fusion needs"):
        FusedDecoder(MLPDecoder(), objective)
