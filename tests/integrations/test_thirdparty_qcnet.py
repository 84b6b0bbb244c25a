"""The Integrations page's QCNet recipes, verbatim, on the real QCNet (its Argoverse 2 size)
with scenes from QCNet's own feature functions on synthetic tracks and a synthetic map."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

pytest.importorskip("torch_geometric", reason="the real-predictor tests need torch-geometric")
pytest.importorskip("pytorch_lightning", reason="HiVT and QCNet are pytorch_lightning modules")
pytest.importorskip("torchmetrics", reason="HiVT and QCNet import torchmetrics")
pytest.importorskip("pandas", reason="QCNet's feature functions read pandas frames")

from test_integration_recipes import run
from thirdparty import checks
from thirdparty import qcnet as real

from longtail_contrast import LongTailObjective, OutputCapture, agent_indices

pytestmark = pytest.mark.slow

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
    checks.train_two_epochs(model, list(loader), model.encoder.agent_encoder)


def test_the_objective_survives_checkpoints_and_copies(
    model: torch.nn.Module, loader: object
) -> None:
    # QCNet's classes pickle by their module names, which HiVT shares
    checks.check_copies(model, lambda: QCNetWithSAIL(**real.HPARAMS), list(loader),
                        pickling=lambda: real.registered(QCNET))  # fmt: skip


def test_the_lightning_recipe_on_the_real_qcnet(loader: object, tmp_path: Path) -> None:
    torch.manual_seed(0)
    checks.lightning_recipe(run, fitted(QCNetWithSAIL(**real.HPARAMS), loader), loader, tmp_path)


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
