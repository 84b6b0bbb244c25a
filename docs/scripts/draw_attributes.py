"""Draw docs/images/attributes.png: the three long-tail attributes of real ETH/UCY windows.

Usage: ``python docs/scripts/draw_attributes.py [SCENE_FILE]`` with an ETH/UCY text file
(``frame ped_id x y``, tab-separated, frame step 10 = 0.4 s); the default is the ETH test
scene in the shared copy next to the project checkout. Every pedestrian window of 8
observed + 12 future steps becomes one sample; the prediction error is that of a
constant-velocity prediction, neighbours are the other pedestrians of the same frames.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

from longtail_contrast.attributes import collision_risk, prediction_error, state_complexity

OBSERVED, FUTURE, FRAME_STEP, DT = 8, 12, 10, 0.4
DEFAULT_SCENE = Path(__file__).resolve().parents[3] / "shared/data/eth_ucy/eth/test/biwi_eth.txt"


def windows(path: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Target tracks ``(N, T, 2)``, neighbour tracks ``(N, A, T, 2)`` and their validity."""
    rows = np.loadtxt(path)
    frames = np.unique(rows[:, 0])
    length = OBSERVED + FUTURE
    position = {(f, p): (x, y) for f, p, x, y in rows}
    people_at = {f: rows[rows[:, 0] == f, 1] for f in frames}
    targets, neighbours, neighbour_valid = [], [], []
    for start in frames:
        window = start + FRAME_STEP * np.arange(length)
        present = set(people_at[start])
        for frame in window[1:]:
            present &= set(people_at.get(frame, ()))
        others = sorted(set().union(*(people_at.get(f, ()) for f in window)))
        for person in sorted(present):
            targets.append([position[(f, person)] for f in window])
            track = [
                [position.get((f, o), (0.0, 0.0)) for f in window] for o in others if o != person
            ]
            seen = [[(f, o) in position for f in window] for o in others if o != person]
            neighbours.append(track)
            neighbour_valid.append(seen)
    width = max(len(n) for n in neighbours)
    pos = torch.zeros(len(targets), width, length, 2)
    valid = torch.zeros(len(targets), width, length, dtype=torch.bool)
    for i, (track, seen) in enumerate(zip(neighbours, neighbour_valid, strict=True)):
        if track:
            pos[i, : len(track)] = torch.tensor(track)
            valid[i, : len(seen)] = torch.tensor(seen)
    return torch.tensor(targets, dtype=torch.float32), pos, valid


def main() -> None:
    scene = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_SCENE
    target, others, others_valid = windows(scene)
    observed, future = target[:, :OBSERVED], target[:, OBSERVED:]
    velocity = (observed[:, -1] - observed[:, -2]) / DT
    steps = torch.arange(1, FUTURE + 1).view(1, FUTURE, 1) * DT
    constant_velocity = (observed[:, -1:] + velocity.unsqueeze(1) * steps).unsqueeze(1)
    y_e = prediction_error(constant_velocity, future)
    y_r = collision_risk(target, others, DT, others_valid=others_valid)
    y_s = state_complexity(target, DT)

    figure, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    pairs = ((y_e, y_r, "prediction error $y_e$ (m)", "collision risk $y_r$ (1/s)"),
             (y_e, y_s, "prediction error $y_e$ (m)", "state complexity $y_s$"),
             (y_r, y_s, "collision risk $y_r$ (1/s)", "state complexity $y_s$"))  # fmt: skip
    for ax, (x, y, x_label, y_label) in zip(axes, pairs, strict=True):
        ax.scatter(x, y, s=6, alpha=0.5)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.grid(alpha=0.3)
    figure.suptitle(f"{len(target)} ETH/UCY windows of {scene.name} (constant-velocity predictor)")
    figure.tight_layout()
    out = Path(__file__).resolve().parents[1] / "images" / "attributes.png"
    figure.savefig(out, dpi=110)
    print(f"wrote {out} ({len(target)} samples)")


if __name__ == "__main__":
    main()
