"""Trajectory augmentation (simplify + shift + mask + subset) against shapely's simplify.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_augment.py`` from the benchmarks
folder of a venv with shapely). 10,000 vehicle-like trajectories of 20 points (10 Hz, 2 s,
2-15 m/s, random yaw rates, 0.1 m tracking noise) are augmented by the four functions of
``longtail_contrast.augment`` (RDP at 0.5 m, a shift of up to 1 m, a mask with keep
probability 0.7 and a subset of ratio 0.7, each on the whole set) and simplified by shapely's
vectorised ``shapely.simplify(shapely.linestrings(coords), 0.5)``, run side by side.

The main baseline is ``preserve_topology=False``: GEOS's plain Douglas-Peucker, the same
algorithm as ours (distance to the segment, strict ``>``), and 10x faster than shapely's default
topology-preserving simplifier, which is printed too for reference. Before timing, the kept
points are checked against GEOS's, trajectory by trajectory. Torch runs on ``--threads``
threads (default 1, like GEOS). Prints one line per comparison (medians).
"""

from __future__ import annotations

import argparse

import numpy as np
import shapely
import torch
from _timing import interleaved_medians, report

from longtail_contrast.augment import (
    AttributeGuidedAugmenter,
    random_mask,
    shift,
    simplify,
    subset,
)


def vehicle_histories(num: int, steps: int, seed: int) -> torch.Tensor:
    """``(num, steps, 2)`` float32 histories: constant speed and yaw rate, plus noise (metres)."""
    generator = torch.Generator().manual_seed(seed)
    dt = 0.1
    speed = 2 + 13 * torch.rand(num, 1, generator=generator)
    yaw_rate = 0.3 * torch.randn(num, 1, generator=generator)
    heading = 2 * torch.pi * torch.rand(num, 1, generator=generator) + yaw_rate * dt * torch.arange(
        steps
    )
    velocity = torch.stack([speed * torch.cos(heading), speed * torch.sin(heading)], dim=2)
    noise = 0.1 * torch.randn(num, steps, 2, generator=generator)
    return (velocity * dt).cumsum(dim=1) + noise


def random_walks(num: int, steps: int, seed: int) -> torch.Tensor:
    """``(num, steps, 2)`` unit-step Gaussian random walks: the deep-recursion worst case."""
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(num, steps, 2, generator=generator).cumsum(dim=1)


def agreement_with_geos(traj: torch.Tensor, tolerance: float) -> float:
    """Share of trajectories whose kept points equal GEOS's (both in float64)."""
    coords = traj.double()
    valid = torch.ones(traj.shape[:2], dtype=torch.bool)
    _, keep = simplify(coords, valid, tolerance)
    simplified = shapely.simplify(
        shapely.linestrings(coords.numpy()), tolerance, preserve_topology=False
    )
    same = 0
    for row, geometry in enumerate(simplified):
        ours = coords[row][keep[row]].numpy()
        theirs = shapely.get_coordinates(geometry)
        same += int(ours.shape == theirs.shape and np.array_equal(ours, theirs))
    return same / traj.shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--num", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--tolerance", type=float, default=0.5, help="RDP tolerance, metres")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    tolerance = args.tolerance
    traj = vehicle_histories(args.num, args.steps, seed=0)
    walks = random_walks(args.num, args.steps, seed=1)
    valid = torch.ones(args.num, args.steps, dtype=torch.bool)
    coords, walk_coords = traj.double().numpy(), walks.double().numpy()
    generator = torch.Generator()

    kept = simplify(traj, valid, tolerance)[1].sum(dim=1).float().mean()
    print(
        f"augment N={args.num} T={args.steps} tolerance={tolerance} m, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads), shapely {shapely.__version__} "
        f"(GEOS {shapely.geos_version_string}); RDP keeps {kept:.2f} points on average"
    )
    for name, data in (("vehicle histories", traj), ("random walks", walks)):
        share = agreement_with_geos(data, tolerance)
        print(f"kept points identical to GEOS's Douglas-Peucker on {name}: {share:.2%}")

    def all_four() -> None:
        generator.manual_seed(0)
        simplify(traj, valid, tolerance)
        shift(traj, valid, 1.0, generator)
        random_mask(traj, valid, 0.7, generator)
        subset(traj, valid, 0.7, generator)

    def geos_plain() -> None:
        shapely.simplify(shapely.linestrings(coords), tolerance, preserve_topology=False)

    def geos_default() -> None:
        shapely.simplify(shapely.linestrings(coords), tolerance)

    t_ours, t_geos = interleaved_medians(all_four, geos_plain, args.repeats)
    report(
        "simplify+shift+mask+subset vs shapely.simplify (plain Douglas-Peucker)",
        t_ours,
        t_geos,
        "shapely",
        "<= 2",
    )
    t_ours, t_geos = interleaved_medians(lambda: simplify(traj, valid, tolerance), geos_plain)
    report(
        "simplify alone vs shapely.simplify (plain Douglas-Peucker)",
        t_ours,
        t_geos,
        "shapely",
        "<= 2",
    )
    t_ours, t_geos = interleaved_medians(
        lambda: simplify(walks, valid, tolerance),
        lambda: shapely.simplify(
            shapely.linestrings(walk_coords), tolerance, preserve_topology=False
        ),
        args.repeats,
    )
    report(
        "simplify alone vs shapely.simplify on random walks (deep recursion)",
        t_ours,
        t_geos,
        "shapely",
        "info",
    )
    t_ours, t_geos = interleaved_medians(all_four, geos_default, repeats=5, warmup=1)
    report(
        "simplify+shift+mask+subset vs shapely.simplify (default preserve_topology=True)",
        t_ours,
        t_geos,
        "shapely",
        "info",
    )

    augmenter = AttributeGuidedAugmenter()
    attributes = torch.randn(args.num, 3, generator=torch.Generator().manual_seed(2))

    def augment_view() -> None:
        generator.manual_seed(0)
        with torch.no_grad():
            augmenter(traj, valid, attributes, generator)

    t_ours, t_geos = interleaved_medians(augment_view, geos_plain, args.repeats)
    report(
        "AttributeGuidedAugmenter forward (training mode, one strategy each) vs shapely.simplify",
        t_ours,
        t_geos,
        "shapely",
        "info",
    )


if __name__ == "__main__":
    main()
