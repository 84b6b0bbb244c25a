"""LongTailCallback in a real Lightning Trainer, of both packages (``lightning.pytorch`` and the
standalone ``pytorch_lightning`` that HiVT and QCNet use): momentum steps, EFC's schedule,
logging, and the objective's state in the checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

pytest.importorskip("lightning.pytorch")

from longtail_contrast import LongTailObjective

pytestmark = pytest.mark.slow

D = 8
PACKAGES = ("lightning.pytorch", "pytorch_lightning")


def package(name: str) -> tuple[object, type]:
    """The Lightning package ``name`` and the library's callback for it."""
    pl = pytest.importorskip(name)
    if name == "pytorch_lightning":
        from longtail_contrast.integrations.pytorch_lightning import LongTailCallback
    else:
        from longtail_contrast.integrations.lightning import LongTailCallback
    return pl, LongTailCallback


def predictor_class(name: str) -> type:
    """`ToyPredictor`'s behaviour on the ``LightningModule`` of package ``name``."""
    pl, _ = package(name)
    return type("ToyPredictor", (_Toy, pl.LightningModule), {})


class _Toy:
    """An encoder of 4-step histories, a linear decoder of 6 future steps, and the objective."""

    def __init__(self, num_samples: int) -> None:
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(8, D), nn.Tanh(), nn.Linear(D, D))
        self.decoder = nn.Linear(D, 12)
        self.objective = LongTailObjective(
            self.encoder, D, num_samples, warmup_epochs=1, recluster_every=1, queue_size=64,
            num_negatives=8, num_clusters=3, efc_backend="torch", epochs=2,
        )  # fmt: skip

    def training_step(self, batch: tuple[torch.Tensor, ...], batch_idx: int) -> torch.Tensor:
        history, future, indices = batch
        embedding = self.encoder(history.flatten(1))
        task = (self.decoder(embedding) - future.flatten(1)).square().mean()
        view = history + 0.05 * torch.randn_like(history)
        terms = self.objective(
            embedding, indices, key=self.objective.key(view.flatten(1)),
            view=self.encoder(view.flatten(1)),
        )  # fmt: skip
        return task + terms["loss"]

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=1e-2)


def loader(n: int = 96) -> DataLoader:
    generator = torch.Generator().manual_seed(0)
    velocity = torch.randn(n, 1, 2, generator=generator)
    track = velocity * torch.arange(10).float().view(1, -1, 1)
    return DataLoader(TensorDataset(track[:, :4], track[:, 4:], torch.arange(n)), batch_size=16)


ToyPredictor = predictor_class("lightning.pytorch")


def trainer(
    tmp_path: Path, epochs: int = 2, name: str = "lightning.pytorch", callback_of: str = ""
) -> object:
    """A trainer of package ``name`` with the callback of package ``callback_of`` (default:
    ``name``)."""
    pl, _ = package(name)
    _, callback = package(callback_of or name)
    return pl.Trainer(
        max_epochs=epochs, accelerator="cpu", devices=1, callbacks=[callback()],
        logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, default_root_dir=tmp_path,
    )  # fmt: skip


@pytest.mark.parametrize("name", PACKAGES)
def test_two_epochs_cluster_log_and_keep_the_state_in_the_checkpoint(
    tmp_path: Path, name: str
) -> None:
    torch.manual_seed(0)
    model = predictor_class(name)(96)
    run = trainer(tmp_path, name=name)
    run.fit(model, loader())
    objective = model.objective
    assert objective.efc.num_clusterings == 2  # after the warm-up epoch and the next one
    assert len(objective.efc.stability) == 1
    metrics = run.callback_metrics
    for term in ("amcl", "fdcl", "loss", "momentum"):
        assert torch.isfinite(metrics[f"longtail/{term}_step"]), term
        assert torch.isfinite(metrics[f"longtail/{term}_epoch"]), term
    assert "longtail/ari" in metrics and "longtail/cluster_size_0" in metrics
    # the last of the 12 steps of 2 epochs used the schedule's end, m = m_f
    assert float(metrics["longtail/momentum_step"]) == pytest.approx(0.999)
    path = tmp_path / "model.ckpt"
    run.save_checkpoint(path)
    restored = predictor_class(name)(96)
    restored.load_state_dict(torch.load(path, weights_only=False)["state_dict"])
    for key, value in objective.state_dict().items():
        torch.testing.assert_close(restored.objective.state_dict()[key], value, msg=key)


@pytest.mark.parametrize("name", PACKAGES)
def test_the_callback_needs_an_objective(tmp_path: Path, name: str) -> None:
    class NoObjective(predictor_class(name)):
        def __init__(self) -> None:
            super().__init__(96)
            self.objective = None

        def training_step(self, batch: tuple[torch.Tensor, ...], batch_idx: int) -> torch.Tensor:
            history, future, _ = batch
            return (self.decoder(self.encoder(history.flatten(1))) - future.flatten(1)).abs().mean()

    with pytest.raises(TypeError, match="must be a LongTailObjective"):
        trainer(tmp_path, 1, name).fit(NoObjective(), loader())


def test_a_trainer_refuses_the_other_packages_module(tmp_path: Path) -> None:
    """Why there are two callbacks: a trainer takes only its own package's modules (HiVT and
    QCNet subclass ``pytorch_lightning.LightningModule``)."""
    with pytest.raises(TypeError, match="LightningModule"):
        trainer(tmp_path, 1).fit(predictor_class("pytorch_lightning")(96), loader())


@pytest.mark.parametrize("name", PACKAGES)
def test_either_packages_callback_runs_under_either_trainer(tmp_path: Path, name: str) -> None:
    """What the Integrations page says: a trainer takes only its own package's modules, but
    it runs the other package's callback, schedule, checkpoint and resume included."""
    other = next(p for p in PACKAGES if p != name)
    torch.manual_seed(0)
    model = predictor_class(name)(96)
    run = trainer(tmp_path, 1, name, callback_of=other)
    run.fit(model, loader())
    assert model.objective.efc.num_clusterings == 1  # after the warm-up epoch
    path = tmp_path / "one.ckpt"
    run.save_checkpoint(path)
    resumed = predictor_class(name)(96)
    trainer(tmp_path, 2, name, callback_of=other).fit(resumed, loader(), ckpt_path=path)
    assert resumed.objective.efc.num_clusterings == 2
