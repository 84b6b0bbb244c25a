"""Draw docs/images/efc_stability.png: EFC's ARI curve on features that become separable.

Usage: ``python docs/scripts/draw_efc_stability.py``. 2,000 samples of 5 long-tailed classes
get features that move, over 120 epochs, from pure noise towards their class centres (a
stand-in for an encoder whose feature space organises during training). EFC runs with the
paper's schedule: 10 warm-up epochs, re-clustering every 5 epochs, 5 clusters.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from longtail_contrast import EvolvingFeatureClustering
from longtail_contrast.plots import plot_stability


def main() -> None:
    generator = torch.Generator().manual_seed(0)
    num, dim, epochs = 2000, 16, 120
    shares = torch.tensor([0.5, 0.25, 0.13, 0.08, 0.04])
    classes = torch.multinomial(shares, num, replacement=True, generator=generator)
    centres = 4 * torch.randn(5, dim, generator=generator)
    noise = torch.randn(num, dim, generator=generator)
    efc = EvolvingFeatureClustering(num, dim, num_clusters=5, warmup_epochs=10, recluster_every=5)
    for epoch in range(epochs):
        progress = min(1.0, epoch / 80)
        jitter = 0.3 * torch.randn(num, dim, generator=generator)
        features = (1 - progress) * 3 * noise + progress * centres[classes] + jitter
        efc.update(features, torch.arange(num))
        efc.recluster_if_due(epoch)
    figure, ax = plt.subplots(figsize=(6, 3))
    plot_stability(efc.cluster_epochs[1:].tolist(), efc.stability, ax=ax)
    ax.set_title("EFC stability: features organising over 120 epochs (synthetic)")
    figure.tight_layout()
    out = Path(__file__).resolve().parents[1] / "images" / "efc_stability.png"
    figure.savefig(out, dpi=110)
    print(f"wrote {out}; {efc.num_clusterings} clusterings, last ARI {efc.stability[-1]:.3f}")


if __name__ == "__main__":
    main()
