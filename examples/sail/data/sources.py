"""The data sources of the SAIL example's commands: where a run's samples come from."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from ..flags import add_fields, option
from .samples import AgentSamples

__all__ = ["SOURCES", "SourceConfig", "add_source_arguments", "load_samples"]

SOURCES = ("nuscenes", "eth_ucy")


@dataclass(frozen=True)
class SourceConfig:
    """Where a run's samples come from; a run's checkpoint stores it, and its flags are
    generated from these fields."""

    source: str = option("nuscenes", "the dataset", choices=SOURCES)
    dataroot: Path | None = option(None, "nuScenes folder (tables and maps/)")
    version: str = option("v1.0-mini", "the nuScenes version")
    train_split: str | None = option(None, "default: mini_train / train")
    eval_split: str | None = option(None, "default: mini_val, val (trainval) or test (ETH/UCY)")
    root: Path | None = option(None, "ETH/UCY folder with eth/, hotel/, ...")
    scene: str = option("eth", "the left-out ETH/UCY scene")
    max_neighbours: int = option(16, "neighbours kept per target, the nearest", minimum=0)

    def to_dict(self) -> dict[str, str | int | None]:
        """Plain values (paths as strings), for a checkpoint or a JSON file."""
        return {name: str(value) if isinstance(value, Path) else value
                for name, value in vars(self).items()}  # fmt: skip

    @classmethod
    def from_dict(cls, values: dict[str, str | int | None]) -> SourceConfig:
        """The configuration `to_dict` gave."""
        paths = ("dataroot", "root")
        return cls(**{name: Path(value) if name in paths and value is not None else value
                      for name, value in values.items()})  # fmt: skip


def add_source_arguments(parser: argparse.ArgumentParser) -> None:
    """The data-source flags shared by `train`, `evaluate` and `demo`, and ``--baseline-fde``."""
    group = parser.add_argument_group("data")
    add_fields(group, SourceConfig)
    group.add_argument(
        "--baseline-fde",
        type=Path,
        help="per-sample minFDE of another model on the split this command reads, for y_e",
    )


def load_samples(config: SourceConfig, split: str) -> AgentSamples:
    """The ``"train"`` or ``"eval"`` samples of the source ``config`` names."""
    if config.source == "eth_ucy":
        from .eth_ucy import EthUcySource

        if config.root is None:
            raise SystemExit("--source eth_ucy needs --root")
        name = config.train_split if split == "train" else config.eval_split
        name = name or ("train" if split == "train" else "test")
        return EthUcySource(config.root, config.scene, name).samples(config.max_neighbours)
    from .nuscenes_source import NuScenesSource

    if config.dataroot is None:
        raise SystemExit("--source nuscenes needs --dataroot")
    mini = config.version.endswith("mini")
    name = config.train_split if split == "train" else config.eval_split
    name = name or {("train", True): "mini_train", ("train", False): "train"}.get(
        (split, mini), "mini_val" if mini else "val"
    )
    source = NuScenesSource(
        config.dataroot, config.version, name, max_neighbours=config.max_neighbours
    )
    return source.samples()
