"""The SAIL training loop: it trains, clusters, checkpoints atomically and resumes exactly."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import pytest
import torch

from examples.sail.data.eth_ucy import read_windows
from examples.sail.data.prepared import prepare
from examples.sail.model.errors import predict
from examples.sail.model.predictor import SAILConfig
from examples.sail.training.checkpoints import load_checkpoint, save_checkpoint
from examples.sail.training.config import TrainConfig
from examples.sail.training.trainer import Trainer

pytestmark = pytest.mark.slow


def tiny_split(folder: Path) -> Path:
    """Six pedestrians walking at different speeds and headings for 30 annotation steps."""
    lines = []
    for person in range(6):
        heading = person * 1.0
        speed = 0.3 + 0.1 * person
        for step in range(30):
            x = speed * step * torch.cos(torch.tensor(heading)).item() + person
            y = speed * step * torch.sin(torch.tensor(heading)).item()
            lines.append(f"{10 * step}\t{person}.0\t{x:.3f}\t{y:.3f}")
    folder.mkdir(parents=True)
    path = folder / "tiny.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def config() -> TrainConfig:
    return TrainConfig(
        epochs=3, batch_size=16, lr=3e-3, warmup_epochs=1, recluster_every=1, num_clusters=3,
        queue_size=64, num_negatives=16, model=SAILConfig(num_modes=3),
    )  # fmt: skip


def test_training_lowers_the_loss_and_clusters(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    trainer = Trainer(config(), data)
    first = trainer.train_epoch()
    for _ in range(2):
        last = trainer.train_epoch()
    assert set(first) == {"task", "attr", "amcl", "fdcl", "policy"}
    assert all(torch.isfinite(torch.tensor(v)) for v in last.values())
    assert last["task"] < first["task"]
    # one warm-up epoch without labels, then a clustering at the end of every epoch
    assert trainer.objective.efc.num_clusterings == 3
    positions, probs = predict(trainer.model, data)
    assert positions.shape == (len(data), 3, 12, 2) and torch.isfinite(positions).all()
    assert torch.allclose(probs.sum(-1), torch.ones(len(data)))


def test_resuming_from_a_checkpoint_equals_training_straight_through(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    straight = Trainer(config(), data)
    for _ in range(2):
        straight.train_epoch()

    first = Trainer(config(), data)
    first.train_epoch()
    path = save_checkpoint(first, tmp_path / "run")
    resumed = Trainer(config(), data)
    resumed.load_state_dict(load_checkpoint(path))
    resumed.train_epoch()
    for a, b in zip(
        straight.model.state_dict().values(), resumed.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)
    assert torch.equal(straight.objective.amcl.queue.keys, resumed.objective.amcl.queue.keys)
    assert not (tmp_path / "run" / ".checkpoint.pt.tmp").exists()  # written, then renamed


def test_ablations_switch_their_terms_off(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    ablated = config()
    ablated.amcl = ablated.fdcl = ablated.adp = ablated.agta = False
    assert set(Trainer(ablated, data).train_epoch()) == {"task"}
    no_agta = config()
    no_agta.agta = False
    trainer = Trainer(no_agta, data)
    assert set(trainer.train_epoch()) == {"task", "attr", "amcl", "fdcl"}
    policy = trainer.augmenter.policy(torch.randn(5, 3))[0]
    assert torch.allclose(policy, torch.full((5, 4), 0.25))  # random augmentation, untrained


def test_static_clustering_clusters_once(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    static = config()
    static.efc = False
    trainer = Trainer(static, data)
    for _ in range(3):
        trainer.train_epoch()
    assert trainer.objective.efc.num_clusterings == 1


def test_a_truncated_checkpoint_is_never_loaded_as_good(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    trainer = Trainer(config(), data)
    trainer.train_epoch()
    path = save_checkpoint(trainer, tmp_path / "run")
    whole = path.read_bytes()
    # a crash mid-write leaves only the temporary file: the last good checkpoint stays
    (tmp_path / "run" / ".checkpoint.pt.tmp").write_bytes(whole[: len(whole) // 2])
    assert load_checkpoint(path)["epoch"] == 1
    # and a checkpoint damaged some other way is refused, not half-loaded
    path.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(RuntimeError, match="not a readable checkpoint"):
        load_checkpoint(path)


def test_spawned_dataloader_workers_give_the_same_training(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    in_process = Trainer(config(), data)
    in_process.train_epoch()
    with_workers = config()
    with_workers.workers = 1  # a spawned process assembles the batches
    spawned = Trainer(with_workers, data)
    spawned.train_epoch()
    for a, b in zip(
        in_process.model.state_dict().values(), spawned.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)


def test_the_command_line_sets_the_epoch_size_and_the_refit() -> None:
    from examples.sail.training.cli import build_parser, config_from_args

    parser = build_parser("train")
    args = parser.parse_args(["--samples-per-epoch", "64", "--mode-refit-epochs", "0"])
    history = torch.zeros(1, 8, 2)
    # model_config reads only the shapes of the samples
    samples = type("Shapes", (), {"history": history, "future": torch.zeros(1, 12, 2)})()
    config = config_from_args(args, samples)
    assert config.samples_per_epoch == 64 and config.mode_refit_epochs == 0
    assert config_from_args(parser.parse_args([]), samples).samples_per_epoch is None
    for flag, bad in (("--samples-per-epoch", "0"), ("--mode-refit-epochs", "-1")):
        with pytest.raises(SystemExit):
            parser.parse_args([flag, bad])


def test_the_command_line_sets_the_objective_options() -> None:
    from examples.sail.training.cli import build_parser, config_from_args

    parser = build_parser("train")
    samples = type(
        "Shapes", (), {"history": torch.zeros(1, 8, 2), "future": torch.zeros(1, 12, 2)}
    )()
    default = config_from_args(parser.parse_args([]), samples)
    assert (default.fdcl_during_warmup, default.efc_normalize, default.projection_dim) == (
        False, False, None,
    )  # fmt: skip
    flags = ["--fdcl-during-warmup", "--efc-normalize", "--projection-dim", "64"]
    chosen = config_from_args(parser.parse_args(flags), samples)
    assert (chosen.fdcl_during_warmup, chosen.efc_normalize, chosen.projection_dim) == (
        True, True, 64,
    )  # fmt: skip
    assert TrainConfig.from_dict(asdict(chosen)) == chosen
    with pytest.raises(SystemExit):
        parser.parse_args(["--projection-dim", "0"])


def test_the_trainer_is_built_on_the_objective(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    options = config()
    options.projection_dim, options.efc_normalize = 16, True
    trainer = Trainer(options, data)
    objective = trainer.objective
    # the decoder reads the heads L_attr supervises; the momentum copy is of the predictor
    assert objective.attribute_heads is trainer.model.attribute_heads
    assert objective.key_encoder.online.model is trainer.model
    optimised = {id(p) for group in trainer.optimizer.param_groups for p in group["params"]}
    assert all(id(p) in optimised for p in objective.projection.parameters())
    assert len(optimised) == sum(1 for _ in trainer.model.parameters()) + sum(
        1 for _ in trainer.augmenter.parameters()
    ) + sum(1 for _ in objective.projection.parameters())  # every parameter once
    before = [p.clone() for p in objective.projection.parameters()]
    first = trainer.train_epoch()
    assert float(first["fdcl"]) == 0.0  # the paper: FDCL waits for the first clustering
    after = objective.projection.parameters()
    assert all(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    bank = objective.efc.bank[objective.efc.seen]
    torch.testing.assert_close(bank.norm(dim=1), torch.ones(len(bank)))
    assert trainer.train_epoch()["fdcl"] > 0  # clustered after epoch 1
    path = save_checkpoint(trainer, tmp_path / "run")
    resumed = Trainer(options, data)
    resumed.load_state_dict(load_checkpoint(path))
    for name, value in objective.state_dict().items():
        assert torch.equal(value, resumed.objective.state_dict()[name]), name


def test_fdcl_on_the_key_makes_no_second_online_pass(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    options = config()
    options.fdcl_view, options.fdcl_during_warmup = "key", True
    trainer = Trainer(options, data)

    def no_second_pass(*args: object, **kwargs: object) -> None:
        raise AssertionError("the online view pass ran")

    trainer.model.embed = no_second_pass
    terms = trainer.train_epoch()
    assert {"amcl", "fdcl", "policy"} <= set(terms) and terms["fdcl"] > 0
    options.amcl = False
    with pytest.raises(ValueError, match="needs both on"):
        Trainer(options, data)


def _cli(root: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "examples.sail.train", "--source", "eth_ucy", "--root",
            str(root), "--scene", "eth", "--epochs", "3", "--warmup-epochs", "1",
            "--recluster-every", "1", "--batch-size", "16", "--modes", "3", "--dim", "16",
            "--mode-refit-epochs", "2", "--out", str(out), *extra]  # fmt: skip


def test_a_run_killed_mid_epoch_resumes_to_the_same_weights_as_one_run_straight_through(
    tmp_path: Path,
) -> None:
    """SIGKILL as soon as the first checkpoint exists (the run is then in epoch 2, or writing
    its checkpoint), plus the torn temporary file a kill during the write leaves: resuming
    gives the same model, optimiser and objective state, bit for bit, as training once."""
    tiny_split(tmp_path / "eth" / "train")
    # the repository root, where ``python -m examples.sail.train`` finds the examples
    run = {
        "cwd": Path(__file__).resolve().parents[3],
        "env": {**os.environ, "OMP_NUM_THREADS": "1"},
    }
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    subprocess.run(_cli(tmp_path, straight), **run, check=True, capture_output=True)

    process = subprocess.Popen(_cli(tmp_path, killed), **run, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (killed / "checkpoint.pt").exists() and process.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint after 120 s"
        time.sleep(0.01)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert process.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    stopped_at = load_checkpoint(killed / "checkpoint.pt")["epoch"]
    assert 1 <= stopped_at < 3
    (killed / ".checkpoint.pt.tmp").write_bytes(b"PK\x03\x04 torn by a kill")
    subprocess.run([*_cli(tmp_path, killed), "--resume"], **run, check=True, capture_output=True)

    expected, resumed = (
        load_checkpoint(straight / "checkpoint.pt"),
        load_checkpoint(killed / "checkpoint.pt"),
    )
    assert resumed["epoch"] == expected["epoch"] == 3
    for part in ("model", "objective", "augmenter"):
        for name, value in expected[part].items():
            assert torch.equal(resumed[part][name], value), f"{part}.{name}"
    optimiser = expected["optimizer"]["state"]
    assert resumed["optimizer"]["state"].keys() == optimiser.keys()
    for parameter, moments in optimiser.items():
        for name, value in moments.items():
            assert torch.equal(resumed["optimizer"]["state"][parameter][name], value), name


def test_bf16_autocast_trains_to_finite_losses(tmp_path: Path) -> None:
    data = prepare(read_windows(tiny_split(tmp_path / "eth" / "train")).to_samples())
    default = config()
    assert not default.bf16  # float32 unless asked
    # two steps (bf16 is slow on a CPU without AMX)
    trainer = Trainer(replace(default, bf16=True, samples_per_epoch=32), data)
    terms = trainer.train_epoch()
    assert set(terms) == {"task", "attr", "amcl", "fdcl", "policy"}
    assert all(math.isfinite(value) for value in terms.values())
    assert all(parameter.dtype == torch.float32 for parameter in trainer.model.parameters())
