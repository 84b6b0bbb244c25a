"""Draw docs/images/data_flow.png: where the objective hooks into HiVT's and QCNet's step.

Usage: ``python docs/scripts/draw_data_flow.py``. Grey: the predictor's own step, unchanged.
Blue: what the Integrations page's recipe adds (the lines of its blocks). Green: the
objective's state, kept in the predictor's checkpoint.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

OWN, ADDED, STATE = "#e6e6e6", "#d6e6f5", "#dcefd8"
BOXES = {  # name: (x, y, text, colour)
    "batch": (0.0, 3.0, "batch\nHiVT TemporalData /\nQCNet HeteroData", OWN),
    "encoder": (2.6, 3.0, "encoder\nHiVT local_encoder /\nQCNet encoder", OWN),
    "decoder": (5.2, 3.0, "decoder\n(HiVT: behind\nFusedDecoder)", OWN),
    "task": (7.8, 3.0, "the predictor's\nown loss L_task", OWN),
    "attributes": (0.0, 1.5, "flat_attributes,\nAttributeNormalizer\ny (N, 3)", ADDED),
    "view": (2.6, 1.5, "AttributeGuidedAugmenter\nhivt_view / qcnet_view\nthe view", ADDED),
    "second": (5.2, 1.5, "encoder again (online)\nFDCL's second view", ADDED),
    "key": (5.2, 0.3, "momentum copy\nobjective.key(view)\nAMCL's key", STATE),
    "heads": (2.6, 4.5, "attribute heads\n(objective.fuse)", STATE),
    "objective": (
        7.8,
        1.2,
        "LongTailObjective (and y)\nL_attr, AMCL (queue),\nEFC (bank, clusters), FDCL",
        STATE,
    ),
    "loss": (10.4, 2.1, "loss = L_task\n+ terms['loss']\n+ policy loss", ADDED),
}
ARROWS = [
    ("batch", "encoder", ""), ("encoder", "decoder", "z (N, D)"), ("decoder", "task", ""),
    ("batch", "attributes", ""), ("attributes", "view", ""), ("view", "second", ""),
    ("view", "key", ""), ("encoder", "heads", ""), ("heads", "decoder", "HiVT: F_fused"),
    ("encoder", "objective", "z, ids"), ("second", "objective", ""), ("key", "objective", ""),
    ("task", "loss", ""), ("objective", "loss", ""),
]  # fmt: skip


def main() -> None:
    figure, axis = plt.subplots(figsize=(12.5, 5.2))
    width, height = 2.1, 0.9
    for x, y, text, colour in BOXES.values():
        axis.add_patch(plt.Rectangle((x, y), width, height, facecolor=colour, edgecolor="#555"))
        axis.text(x + width / 2, y + height / 2, text, ha="center", va="center", fontsize=7.5)

    def anchor(name: str, towards: str) -> tuple[float, float]:
        x, y = BOXES[name][:2]
        tx, ty = BOXES[towards][:2]
        if abs(tx - x) >= abs(ty - y) * 1.5:
            return (x + width, y + height / 2) if tx > x else (x, y + height / 2)
        return (x + width / 2, y + height) if ty > y else (x + width / 2, y)

    for start, end, label in ARROWS:
        a, b = anchor(start, end), anchor(end, start)
        axis.annotate("", xy=b, xytext=a, arrowprops={"arrowstyle": "->", "color": "#333"})
        if label:
            axis.text((a[0] + b[0]) / 2, (a[1] + b[1]) / 2 + 0.08, label, fontsize=7,
                      ha="center", color="#333")  # fmt: skip
    axis.text(7.8, 0.35, "LongTailCallback / your loop:\nobjective.step(progress) after each\n"
              "optimiser step (EMA), on_epoch_end\n(EFC re-clustering)", fontsize=7.5,
              va="center")  # fmt: skip
    legend = ((OWN, "the predictor's own step", 0.0), (ADDED, "the recipe's lines", 2.6),
              (STATE, "the objective's state (in the checkpoint)", 5.2))  # fmt: skip
    for colour, label, x in legend:
        axis.add_patch(plt.Rectangle((x, 5.75), 0.3, 0.25, facecolor=colour, edgecolor="#555"))
        axis.text(x + 0.4, 5.87, label, fontsize=8, va="center")
    axis.set_xlim(-0.2, 12.7)
    axis.set_ylim(0.1, 6.1)
    axis.axis("off")
    figure.tight_layout()
    out = Path(__file__).resolve().parents[1] / "images" / "data_flow.png"
    figure.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
