"""The Integrations page's HiVT recipes, verbatim, on the real HiVT (HiVT-64, its default
Argoverse 1 size) with batches from HiVT's own processing of synthetic logs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

pytest.importorskip("torch_geometric", reason="the real-predictor tests need torch-geometric")
pytest.importorskip("pytorch_lightning", reason="HiVT and QCNet are pytorch_lightning modules")
pytest.importorskip("torchmetrics", reason="HiVT and QCNet import torchmetrics")
pytest.importorskip("pandas", reason="HiVT's processing reads its logs with pandas")

from test_integration_recipes import recipes, run
from thirdparty import checks
from thirdparty import hivt as real

from longtail_contrast import LongTailObjective, OutputCapture, agent_indices

pytestmark = pytest.mark.slow

if not real.ROOT.exists():
    pytest.skip(
        f"the real HiVT is not at {real.ROOT} (../shared is absent)", allow_module_level=True
    )

BATCHES, SCENES_PER_BATCH, MAX_AGENTS = 2, 2, 6


HIVT = real.load()
NUM_SEQUENCES = BATCHES * SCENES_PER_BATCH  # seq_id is the CSV file number: max + 1


class HiVTWithSAIL(HIVT.HiVT):
    """HiVT with the recipes inserted where the page says: the init block after the
    submodules, the step block after HiVT's own loss (a module-level class, so that
    ``torch.save(model)`` can pickle it)."""

    def __init__(self, **hparams: object) -> None:
        super().__init__(**hparams)
        run("hivt-init", {"self": self, "embed_dim": hparams["embed_dim"],
                          "LongTailObjective": LongTailObjective, "OutputCapture": OutputCapture,
                          "NUM_SEQUENCES": NUM_SEQUENCES, "MAX_AGENTS": MAX_AGENTS})  # fmt: skip

    def recipe_step(self, data: object, batch_idx: int) -> dict[str, object]:
        loss = HIVT.HiVT.training_step(self, data, batch_idx)
        namespace = {"self": self, "data": data, "loss": loss, "torch": torch,
                     "agent_indices": agent_indices, "MAX_AGENTS": MAX_AGENTS}  # fmt: skip
        return run("hivt-terms", run("hivt-step", namespace))

    def training_step(self, data: object, batch_idx: int) -> torch.Tensor:
        return self.recipe_step(data, batch_idx)["loss"]


@pytest.fixture(scope="module")
def loader(tmp_path_factory: pytest.TempPathFactory) -> object:
    return real.loader(HIVT, tmp_path_factory.mktemp("argoverse"), BATCHES, SCENES_PER_BATCH)


@pytest.fixture(scope="module")
def batches(loader: object) -> list:
    return list(loader)


def test_the_index_space_is_sized_from_the_data(loader: object) -> None:
    sized = run("hivt-size", {"train_loader": loader})
    assert sized["NUM_SEQUENCES"] == NUM_SEQUENCES
    assert sized["MAX_AGENTS"] <= MAX_AGENTS


def fitted(model: torch.nn.Module, loader: object) -> torch.nn.Module:
    run("hivt-fit", {"model": model, "train_loader": loader})
    return model


@pytest.fixture(scope="module")
def model(loader: object) -> torch.nn.Module:
    torch.manual_seed(0)
    return fitted(real.build(HIVT, HiVTWithSAIL), loader)


def test_every_term_trains_the_real_local_encoder(model: torch.nn.Module, batches: list) -> None:
    checks.train_two_epochs(model, batches, model.local_encoder)
    # gated fusion: HiVT's own loss reaches the heads the decoder reads, whose predictions
    # are the ones L_attr supervised
    data = batches[0].clone()
    task = HIVT.HiVT.training_step(model, data, 0)
    heads = list(model.objective.attribute_head.parameters())
    grads = torch.autograd.grad(task, heads, allow_unused=True)
    assert sum(g is not None and bool(g.abs().sum() > 0) for g in grads) > len(heads) // 2
    assert model.fusion.output.values.shape == (data.num_nodes, 3)


def test_the_objective_survives_checkpoints_and_copies(
    model: torch.nn.Module, batches: list
) -> None:
    def fuses_with_its_own_heads(other: torch.nn.Module) -> None:
        assert other.decoder.fuse.__self__ is other.objective

    checks.check_copies(model, lambda: real.build(HIVT, HiVTWithSAIL), batches,
                        each_copy=fuses_with_its_own_heads)  # fmt: skip


def test_the_lightning_recipe_on_the_real_hivt(loader: object, tmp_path: Path) -> None:
    torch.manual_seed(0)
    assert "pytorch_lightning" in recipes()["lightning-pl"]
    checks.lightning_recipe(run, fitted(real.build(HIVT, HiVTWithSAIL), loader), loader, tmp_path)


def test_the_view_of_the_unchanged_history_is_hivts_own_processing(batches: list) -> None:
    from longtail_contrast import AugmentedView
    from longtail_contrast.integrations.hivt import hivt_view

    data = batches[0].clone()
    seen = ~data["padding_mask"][:, :20]
    zeros = torch.zeros(len(seen))
    same = AugmentedView(data["positions"][:, :20] * seen.unsqueeze(-1), seen, zeros.long(),
                         zeros, zeros, zeros)  # fmt: skip
    view = hivt_view(data, same)
    for field in ("x", "positions", "padding_mask", "bos_mask"):
        torch.testing.assert_close(view[field], data[field], msg=field)
    assert view is not data and view["x"] is not data["x"]
    with pytest.raises(ValueError, match="view must hold"):
        hivt_view(data, same._replace(traj=same.traj[:, :10], valid=same.valid[:, :10]))
