"""Draw docs/images/augmentations.png: the four AGTA augmentations of one vehicle history.

Usage: ``python docs/scripts/draw_augmentations.py``. One synthetic 2 s history at 10 Hz
(20 points): a vehicle at 8 m/s that changes lane to the left, with 0.1 m of tracking noise,
in the agent-centric frame (current position at the origin, heading along +x). Each panel shows
one augmentation at the augmenter's strongest setting (intensity 1 with the default limits:
RDP tolerance 0.5 m, shift up to 1 m per axis, keep probability 0.5, subset ratio 0.5).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from longtail_contrast.augment import random_mask, shift, simplify, subset


def lane_change_history() -> torch.Tensor:
    """``(1, 20, 2)``: 8 m/s along +x, a 3.5 m smooth lane change, ending at the origin."""
    generator = torch.Generator().manual_seed(3)
    time = torch.arange(20) * 0.1
    x = 8.0 * (time - time[-1])
    y = 3.5 / (1 + torch.exp(-(time - 1.0) * 6)) - 3.5
    track = torch.stack([x, y], dim=1) + 0.1 * torch.randn(20, 2, generator=generator)
    return (track - track[-1]).unsqueeze(0)


def main() -> None:
    traj = lane_change_history()
    valid = torch.ones(1, 20, dtype=torch.bool)
    views = [
        ("Simplify: RDP, $\\epsilon_{rdp}$ = 0.5 m", simplify(traj, valid, 0.5)),
        (
            "Shift: $\\Delta \\sim \\mathcal{U}(-1, 1)^2$ m",
            shift(traj, valid, 1.0, torch.Generator().manual_seed(1)),
        ),
        (
            "Mask: $\\rho$ = 0.5 (current point kept)",
            random_mask(traj, valid, 0.5, torch.Generator().manual_seed(2)),
        ),
        (
            "Subset: $\\gamma$ = 0.5, random start",
            subset(traj, valid, 0.5, torch.Generator().manual_seed(0)),
        ),
    ]
    figure, axes = plt.subplots(2, 2, figsize=(10, 4.6), sharex=True, sharey=True)
    original = traj[0].numpy()
    for ax, (title, (out, out_valid)) in zip(axes.flat, views, strict=True):
        ax.plot(original[:, 0], original[:, 1], "-o", color="0.75", ms=4, lw=1, label="original")
        kept = out[0][out_valid[0]].numpy()
        ax.plot(kept[:, 0], kept[:, 1], "-o", color="tab:red", ms=5, lw=1.5, label="augmented")
        ax.plot([0], [0], "k+", ms=12, mew=1.5)
        ax.set_title(f"{title}: {int(out_valid.sum())} of 20 points valid", fontsize=10)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("x (m), heading along +x")
    for ax in axes[:, 0]:
        ax.set_ylabel("y (m)")
    axes[0, 0].legend(loc="upper left", fontsize=9)
    figure.suptitle("AGTA augmentations of one 2 s lane-change history (10 Hz, + = current)")
    figure.tight_layout()
    out_path = Path(__file__).resolve().parents[1] / "images" / "augmentations.png"
    figure.savefig(out_path, dpi=110)
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
