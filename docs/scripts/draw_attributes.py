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
import torch

from longtail_contrast.attributes import collision_risk, prediction_error, state_complexity

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from examples.sail.data.eth_ucy import DT, FUTURE, read_windows

DEFAULT_SCENE = Path(__file__).resolve().parents[3] / "shared/data/eth_ucy/eth/test/biwi_eth.txt"


def main() -> None:
    scene = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_SCENE
    windows = read_windows(scene)
    observed, future = windows.history, windows.future
    target = torch.cat([observed, future], dim=1)
    others, others_valid = windows.neighbours, windows.neighbours_valid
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
