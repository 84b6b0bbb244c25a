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

pytestmark = pytest.mark.slow

if not real.ROOT.exists():
    pytest.skip(
        f"the real QCNet is not at {real.ROOT} (../shared is absent)", allow_module_level=True
    )

BATCHES, SCENES_PER_BATCH, MAX_AGENTS = 2, 2, 5
QCNET = real.load()
NUM_SCENARIOS = BATCHES * SCENES_PER_BATCH  # the scene_index added to each sample: max + 1


SIZE = {"num_scenarios": NUM_SCENARIOS, "max_agents": MAX_AGENTS}  # the qcnet-build block's


class QCNetWithSAIL(QCNET.QCNet):
    """QCNet with the recipes inserted where the page says (module level: picklable); the
    index space from the hyper-parameters alone."""

    def __init__(self, **hparams: object) -> None:
        super().__init__(**hparams)
        run("qcnet-init", {"self": self, "hidden_dim": hparams["hidden_dim"]})

    def recipe_step(self, data: object, batch_idx: int) -> dict[str, object]:
        loss = QCNET.QCNet.training_step(self, data, batch_idx)
        return run("qcnet-terms", run("qcnet-step", {"self": self, "data": data, "loss": loss}))

    def training_step(self, data: object, batch_idx: int) -> torch.Tensor:
        return self.recipe_step(data, batch_idx)["loss"]


def with_sail() -> torch.nn.Module:
    return QCNetWithSAIL(**real.HPARAMS, **SIZE)


@pytest.fixture(scope="module")
def loader() -> object:
    return real.loader(QCNET, BATCHES, SCENES_PER_BATCH)


def fitted(model: torch.nn.Module, loader: object) -> torch.nn.Module:
    run("qcnet-fit", {"model": model, "train_loader": loader})
    return model


@pytest.fixture(scope="module")
def model(loader: object) -> torch.nn.Module:
    torch.manual_seed(0)
    return fitted(with_sail(), loader)


def test_every_term_trains_the_real_encoder(model: torch.nn.Module, loader: object) -> None:
    checks.train_two_epochs(model, list(loader), model.encoder.agent_encoder)


def test_the_objective_survives_checkpoints_and_copies(
    model: torch.nn.Module, loader: object
) -> None:
    # QCNet's classes pickle by their module names, which HiVT shares
    checks.check_copies(model, with_sail, list(loader),
                        pickling=lambda: real.registered(QCNET))  # fmt: skip


def test_the_lightning_recipe_on_the_real_qcnet(loader: object, tmp_path: Path) -> None:
    torch.manual_seed(0)
    checks.lightning_recipe(run, fitted(with_sail(), loader), loader, tmp_path)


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


def test_the_size_travels_in_the_hyperparameters(loader: object) -> None:
    """The qcnet-size and qcnet-build blocks on QCNet's own batches; the pretrained block's
    call maps a checkpoint of the unmodified QCNet onto it."""
    import argparse

    from longtail_contrast.integrations.pretrained import load_pretrained

    dataset = [scene for batch in loader for scene in batch.to_data_list()]
    sized = run("qcnet-size", {"train_dataset": dataset, "train_loader": loader})
    assert sized["NUM_SCENARIOS"] == NUM_SCENARIOS and sized["MAX_AGENTS"] == MAX_AGENTS
    namespace = {"QCNet": QCNetWithSAIL, "args": argparse.Namespace(**real.HPARAMS), **sized}
    model = run("qcnet-build", namespace)["model"]
    assert model.hparams.num_scenarios * model.hparams.max_agents == len(model.objective.efc.bank)
    torch.manual_seed(1)
    saved = QCNET.QCNet(**real.HPARAMS).state_dict()
    fresh = load_pretrained(model, saved)
    state = model.state_dict()
    assert all(torch.equal(state[name], value) for name, value in saved.items())
    assert len(saved) + len(fresh) == len(state)
