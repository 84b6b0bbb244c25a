"""The Integrations page's QCNet recipes, verbatim, on the real QCNet (its Argoverse 2 size)
with scenes from QCNet's own feature functions on synthetic tracks and a synthetic map."""

from __future__ import annotations

import copy
import io
from pathlib import Path

import pytest
import torch

pytest.importorskip("torch_geometric", reason="the real-predictor tests need torch-geometric")
pytest.importorskip("pytorch_lightning", reason="HiVT and QCNet are pytorch_lightning modules")
pytest.importorskip("torchmetrics", reason="HiVT and QCNet import torchmetrics")
pytest.importorskip("pandas", reason="QCNet's feature functions read pandas frames")

from test_integration_recipes import run
from thirdparty import qcnet as real

from longtail_contrast import LongTailObjective, OutputCapture, agent_indices

if not real.ROOT.exists():
    pytest.skip(
        f"the real QCNet is not at {real.ROOT} (../shared is absent)", allow_module_level=True
    )

BATCHES, SCENES_PER_BATCH, MAX_AGENTS = 2, 2, 5
QCNET = real.load()
NUM_SCENARIOS = BATCHES * SCENES_PER_BATCH  # the scene_index added to each sample: max + 1


class QCNetWithSAIL(QCNET.QCNet):
    """QCNet with the recipes inserted where the page says (module level: picklable)."""

    def __init__(self, **hparams: object) -> None:
        super().__init__(**hparams)
        run("qcnet-init", {"self": self, "hidden_dim": hparams["hidden_dim"],
                           "LongTailObjective": LongTailObjective, "OutputCapture": OutputCapture,
                           "NUM_SCENARIOS": NUM_SCENARIOS, "MAX_AGENTS": MAX_AGENTS})  # fmt: skip

    def recipe_step(self, data: object, batch_idx: int) -> dict[str, object]:
        loss = QCNET.QCNet.training_step(self, data, batch_idx)
        namespace = {"self": self, "data": data, "loss": loss, "torch": torch,
                     "agent_indices": agent_indices, "MAX_AGENTS": MAX_AGENTS}  # fmt: skip
        return run("qcnet-terms", run("qcnet-step", namespace))

    def training_step(self, data: object, batch_idx: int) -> torch.Tensor:
        return self.recipe_step(data, batch_idx)["loss"]


@pytest.fixture(scope="module")
def loader() -> object:
    return real.loader(QCNET, BATCHES, SCENES_PER_BATCH)


def fitted(model: torch.nn.Module, loader: object) -> torch.nn.Module:
    run("qcnet-fit", {"model": model, "train_loader": loader})
    return model


@pytest.fixture(scope="module")
def model(loader: object) -> torch.nn.Module:
    torch.manual_seed(0)
    return fitted(QCNetWithSAIL(**real.HPARAMS), loader)


def test_every_term_trains_the_real_encoder(model: torch.nn.Module, loader: object) -> None:
    assert not model.objective.key_encoder.target._forward_hooks  # built before the capture
    model.objective.efc.warmup_epochs, model.objective.efc.every = 1, 1
    optimizer = torch.optim.Adam(model.parameters(), lr=5e-4)
    encoder = [p for p in model.encoder.agent_encoder.parameters() if p.requires_grad]
    for epoch in range(2):
        for step, data in enumerate(loader):
            out = model.recipe_step(data, step)
            terms = out["terms"]
            assert set(terms) == {"attr", "amcl", "fdcl", "loss"} and torch.isfinite(out["loss"])
            clustered = model.objective.efc.num_clusterings > 0
            assert clustered or float(terms["fdcl"].detach()) == 0.0
            for name in ("attr", "amcl", "fdcl") if clustered else ("attr", "amcl"):
                grads = torch.autograd.grad(terms[name], encoder, retain_graph=True,
                                            allow_unused=True)  # fmt: skip
                reached = sum(g is not None and bool(g.abs().sum() > 0) for g in grads)
                assert reached > len(encoder) // 2, (name, reached, len(encoder))
            optimizer.zero_grad()
            out["loss"].backward()
            optimizer.step()
            model.objective.step(epoch + (step + 1) / BATCHES)
        model.objective.on_epoch_end(epoch + 1)
    assert model.objective.efc.num_clusterings == 2
    assert len(model.objective.amcl.queue) > 0


def test_the_objective_survives_checkpoints_and_copies(
    model: torch.nn.Module, loader: object
) -> None:
    batches = list(loader)
    model.recipe_step(batches[0], 0)  # the capture holds a non-leaf scene_enc now
    restored = QCNetWithSAIL(**real.HPARAMS)
    restored.load_state_dict(model.state_dict())
    for key, value in model.objective.state_dict().items():
        torch.testing.assert_close(restored.objective.state_dict()[key], value, msg=key)
    twin = copy.deepcopy(model)
    buffer = io.BytesIO()
    with real.registered(QCNET):  # QCNet's classes pickle by their (HiVT-shared) module names
        torch.save(model, buffer)
        buffer.seek(0)
        loaded = torch.load(buffer, weights_only=False)
    for other in (twin, loaded):
        assert other.capture is not model.capture and other.capture.output is None
        out = other.recipe_step(list(loader)[1], 1)
        assert torch.isfinite(out["loss"]) and other.capture.output is not None
    assert model.capture.output is not twin.capture.output


def test_the_lightning_recipe_on_the_real_qcnet(loader: object, tmp_path: Path) -> None:
    pl = pytest.importorskip("pytorch_lightning")
    torch.manual_seed(0)
    model = fitted(QCNetWithSAIL(**real.HPARAMS), loader)
    model.objective.efc.warmup_epochs, model.objective.efc.every = 1, 1
    options = {"accelerator": "cpu", "devices": 1, "logger": False, "enable_checkpointing": False,
               "enable_progress_bar": False, "enable_model_summary": False,
               "default_root_dir": tmp_path}  # fmt: skip
    namespace = {"Trainer": pl.Trainer, "EPOCHS": 2, "model": model, "train_loader": loader,
                 "trainer_options": options}  # fmt: skip
    run("lightning-pl", namespace)
    assert model.objective.efc.num_clusterings == 2


def test_the_view_keeps_qcnets_fields_consistent(loader: object) -> None:
    from longtail_contrast import AugmentedView
    from longtail_contrast.integrations.qcnet import qcnet_view

    data = next(iter(loader))
    agent, h = data["agent"], real.HISTORICAL
    seen = agent["valid_mask"][:, :h]
    zeros = torch.zeros(len(seen))
    shifted = AugmentedView((agent["position"][:, :h, :2] + 1.5) * seen.unsqueeze(-1), seen,
                            zeros.long(), zeros, zeros, zeros)  # fmt: skip
    view = qcnet_view(data, shifted, historical_steps=h)["agent"]
    torch.testing.assert_close(view["position"][:, :h, :2], shifted.traj)
    torch.testing.assert_close(view["position"][:, h:], agent["position"][:, h:])  # the future
    steps = view["valid_mask"][:, :h]
    assert not bool(steps[:, 0].any()) and bool((steps[:, 1:] <= seen[:, 1:]).all())
    # the synthetic tracks move at a constant velocity: a shifted history has the same one
    both = steps[:, 1:]
    velocity, original = view["velocity"][:, 1:h, :2][both], agent["velocity"][:, 1:h, :2][both]
    torch.testing.assert_close(velocity, original, atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(view["heading"][:, 1:h][both], agent["heading"][:, 1:h][both],
                               atol=1e-4, rtol=1e-4)  # fmt: skip
    assert agent["position"].data_ptr() != view["position"].data_ptr()  # a copy
