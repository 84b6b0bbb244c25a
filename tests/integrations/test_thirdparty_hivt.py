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

pytestmark = pytest.mark.slow

if not real.ROOT.exists():
    pytest.skip(
        f"the real HiVT is not at {real.ROOT} (../shared is absent)", allow_module_level=True
    )

BATCHES, SCENES_PER_BATCH, MAX_AGENTS = 2, 2, 6


HIVT = real.load()
NUM_SEQUENCES = BATCHES * SCENES_PER_BATCH  # seq_id is the CSV file number: max + 1


SIZE = {"num_sequences": NUM_SEQUENCES, "max_agents": MAX_AGENTS}  # the hivt-build block's


class HiVTWithSAIL(HIVT.HiVT):
    """HiVT with the recipes inserted where the page says: the init block after the
    submodules, the step block after HiVT's own loss (a module-level class, so that
    ``torch.save(model)`` can pickle it). The index space comes from the hyper-parameters
    alone, as in a new process."""

    def __init__(self, **hparams: object) -> None:
        super().__init__(**hparams)
        run("hivt-init", {"self": self, "embed_dim": hparams["embed_dim"]})

    def recipe_step(self, data: object, batch_idx: int) -> dict[str, object]:
        loss = HIVT.HiVT.training_step(self, data, batch_idx)
        return run("hivt-terms", run("hivt-step", {"self": self, "data": data, "loss": loss}))

    def training_step(self, data: object, batch_idx: int) -> torch.Tensor:
        return self.recipe_step(data, batch_idx)["loss"]


def with_sail() -> torch.nn.Module:
    return real.build(HIVT, HiVTWithSAIL, **SIZE)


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
    return fitted(with_sail(), loader)


def test_every_term_trains_the_real_local_encoder(model: torch.nn.Module, batches: list) -> None:
    checks.train_two_epochs(model, batches, model.local_encoder)
    # gated fusion: HiVT's own loss reaches the heads the decoder reads, whose predictions
    # are the ones L_attr supervised
    data = batches[0].clone()
    task = HIVT.HiVT.training_step(model, data, 0)
    heads = list(model.objective.attribute_heads.parameters())
    grads = torch.autograd.grad(task, heads, allow_unused=True)
    assert sum(g is not None and bool(g.abs().sum() > 0) for g in grads) > len(heads) // 2
    assert model.fusion.output.values.shape == (data.num_nodes, 3)


def test_the_objective_survives_checkpoints_and_copies(
    model: torch.nn.Module, batches: list
) -> None:
    def fuses_with_its_own_heads(other: torch.nn.Module) -> None:
        assert other.decoder.fuse.__self__ is other.objective

    checks.check_copies(model, with_sail, batches,
                        each_copy=fuses_with_its_own_heads)  # fmt: skip


def test_the_lightning_recipe_on_the_real_hivt(loader: object, tmp_path: Path) -> None:
    torch.manual_seed(0)
    assert "pytorch_lightning" in recipes()["lightning-pl"]
    checks.lightning_recipe(run, fitted(with_sail(), loader), loader, tmp_path)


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


def one_step_checkpoint(model: torch.nn.Module, loader: object, path: Path) -> Path:
    """``model`` trained one step by a ``pytorch_lightning`` Trainer, which saves it at
    ``path`` as Lightning does."""
    import pytorch_lightning as pl

    trainer = pl.Trainer(max_epochs=1, limit_train_batches=1, logger=False,
                         enable_progress_bar=False, enable_model_summary=False,
                         enable_checkpointing=False, default_root_dir=path.parent)  # fmt: skip
    trainer.fit(model, loader)
    trainer.save_checkpoint(path)
    return path


def test_the_size_travels_in_the_hyperparameters(loader: object, tmp_path: Path) -> None:
    """The hivt-build block: the constants are hyper-parameters, saved in the checkpoint, so
    ``load_from_checkpoint`` rebuilds the same index space without them."""
    import argparse

    sized = run("hivt-size", {"train_loader": loader})
    namespace = {"HiVT": HiVTWithSAIL, "args": argparse.Namespace(**real.HPARAMS), **sized}
    with real.patched_metrics(HIVT):
        model = run("hivt-build", namespace)["model"]
    assert (model.hparams.num_sequences, model.hparams.max_agents) == (
        sized["NUM_SEQUENCES"],
        sized["MAX_AGENTS"],
    )
    assert model.objective.efc.bank.shape[0] == sized["NUM_SEQUENCES"] * sized["MAX_AGENTS"]
    fitted(model, loader)
    one_step_checkpoint(model, loader, tmp_path / "sail.ckpt")
    with real.patched_metrics(HIVT):
        restored = HiVTWithSAIL.load_from_checkpoint(tmp_path / "sail.ckpt")
    assert restored.hparams.max_agents == sized["MAX_AGENTS"]
    for key, value in model.objective.state_dict().items():
        torch.testing.assert_close(restored.objective.state_dict()[key], value, msg=key)


@pytest.fixture(scope="module")
def pretrained(loader: object, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A checkpoint saved by the unmodified HiVT's own Lightning training (one step)."""
    torch.manual_seed(1)
    plain = real.build(HIVT)
    return one_step_checkpoint(plain, loader, tmp_path_factory.mktemp("pretrained") / "hivt.ckpt")


def test_sail_starts_from_a_checkpoint_of_the_unmodified_hivt(pretrained: Path) -> None:
    saved = torch.load(pretrained, map_location="cpu", weights_only=False)["state_dict"]
    torch.manual_seed(2)
    model = with_sail()
    with pytest.raises(RuntimeError, match="decoder"):  # why the call exists
        model.load_state_dict(saved)
    sail_before = {name: module.state_dict() for name, module in
                   (("augmenter", model.augmenter), ("normalizer", model.normalizer))}  # fmt: skip
    heads_before = model.objective.attribute_heads.state_dict()
    fresh = run("hivt-pretrained", {"model": model, "CHECKPOINT": pretrained})["fresh"]
    state = model.state_dict()
    for name, value in saved.items():  # every tensor of the checkpoint landed
        where = (
            name.replace("decoder.", "decoder.decoder.", 1) if name.startswith("decoder.") else name
        )
        torch.testing.assert_close(state[where], value, rtol=0, atol=0, msg=name)
    assert len(saved) + len(fresh) == len(state)
    assert all(name.split(".")[0] in ("objective", "augmenter", "normalizer") for name in fresh)
    # the momentum copy starts from the loaded encoder; SAIL's own modules stay fresh
    online = model.local_encoder.state_dict()
    for name, value in model.objective.key_encoder.target.state_dict().items():
        torch.testing.assert_close(value, online[name], rtol=0, atol=0, msg=name)
    for name, value in heads_before.items():
        torch.testing.assert_close(model.objective.attribute_heads.state_dict()[name], value)
    for module, before in sail_before.items():
        for name, value in before.items():
            torch.testing.assert_close(getattr(model, module).state_dict()[name], value)
