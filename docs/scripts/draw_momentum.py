"""Draw docs/images/momentum_schedule.png: the cosine momentum m(e) and the EMA's horizon.

Usage: ``python docs/scripts/draw_momentum.py``. Left: `CosineMomentumSchedule` with the
paper's 0.95 → 0.999 over 120 epochs, and with the lower final momentum 0.99 that the Momentum
page advises for short runs. Right: the horizon 1 / (1 − m), the number of recent updates the
momentum copy averages over, on a log scale.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from longtail_contrast import CosineMomentumSchedule


def main() -> None:
    epochs = [120 * i / 600 for i in range(601)]
    schedules = {
        "paper: 0.95 → 0.999": CosineMomentumSchedule(base=0.95, final=0.999, total=120),
        "short runs: 0.95 → 0.99": CosineMomentumSchedule(base=0.95, final=0.99, total=120),
    }
    figure, (left, right) = plt.subplots(1, 2, figsize=(8.5, 3.0))
    for label, schedule in schedules.items():
        momentum = [schedule(e) for e in epochs]
        left.plot(epochs, momentum, label=label)
        right.plot(epochs, [1 / (1 - m) for m in momentum], label=label)
    left.set_xlabel("training progress e (epochs of 120)")
    left.set_ylabel("momentum m(e)")
    right.set_xlabel("training progress e (epochs of 120)")
    right.set_ylabel("updates averaged, 1 / (1 − m)")
    right.set_yscale("log")
    for axis in (left, right):
        axis.grid(alpha=0.3)
    left.legend(fontsize=8)
    figure.tight_layout()
    out = Path(__file__).resolve().parents[1] / "images" / "momentum_schedule.png"
    figure.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
