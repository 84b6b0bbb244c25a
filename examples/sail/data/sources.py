"""The data sources of the SAIL example's commands: their flags and their samples."""

from __future__ import annotations

import argparse
from pathlib import Path

from .samples import AgentSamples

__all__ = ["SOURCES", "add_source_arguments", "load_samples"]

SOURCES = ("nuscenes", "eth_ucy")


def add_source_arguments(parser: argparse.ArgumentParser) -> None:
    """The data-source flags shared by `train`, `evaluate` and `demo`."""
    group = parser.add_argument_group("data")
    group.add_argument("--source", choices=SOURCES, default="nuscenes")
    group.add_argument("--dataroot", type=Path, help="nuScenes folder (tables and maps/)")
    group.add_argument("--version", default="v1.0-mini")
    group.add_argument("--train-split", default=None, help="default: mini_train / train")
    group.add_argument(
        "--eval-split", default=None, help="default: mini_val, val (trainval) or test (ETH/UCY)"
    )
    group.add_argument("--root", type=Path, help="ETH/UCY folder with eth/, hotel/, ...")
    group.add_argument("--scene", default="eth", help="the left-out ETH/UCY scene")
    group.add_argument("--max-neighbours", type=int, default=16)
    group.add_argument(
        "--baseline-fde",
        type=Path,
        help="per-sample minFDE of another model on the split this command reads, for y_e",
    )


def load_samples(args: argparse.Namespace, split: str) -> AgentSamples:
    """The ``"train"`` or ``"eval"`` samples of the source the flags name."""
    if args.source == "eth_ucy":
        from .eth_ucy import EthUcySource

        if args.root is None:
            raise SystemExit("--source eth_ucy needs --root")
        name = args.train_split if split == "train" else args.eval_split
        name = name or ("train" if split == "train" else "test")
        return EthUcySource(args.root, args.scene, name).samples(args.max_neighbours)
    from .nuscenes_source import NuScenesSource

    if args.dataroot is None:
        raise SystemExit("--source nuscenes needs --dataroot")
    mini = args.version.endswith("mini")
    name = args.train_split if split == "train" else args.eval_split
    name = name or {("train", True): "mini_train", ("train", False): "train"}.get(
        (split, mini), "mini_val" if mini else "val"
    )
    source = NuScenesSource(args.dataroot, args.version, name, max_neighbours=args.max_neighbours)
    return source.samples()
