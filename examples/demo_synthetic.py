"""Train a tiny trajectory encoder with AMCL + FDCL on synthetic long-tailed motion.

The library's components alone, without a predictor (the main job, the reference SAIL
predictor, is ``bash scripts/demo.sh``). It generates agent-centric trajectories from five
motion patterns with a long-tailed frequency (lane keeping >> braking > lane change > sharp
turn > hard acceleration),
makes two jittered views of each, and trains an MLP encoder with

* AMCL between the online encoder's view and the momentum encoder's other view,
  with the cosine momentum schedule, and
* FDCL between the two views, on pseudo-labels from EFC: a memory bank of the
  embeddings, clustered by k-means after a warm-up and every few epochs (the
  true patterns are only used to score the result).

It prints the epoch-mean losses, the agreement (ARI) of the pseudo-labels with
the true patterns at each re-clustering, and a nearest-centroid accuracy of the
embedding per pattern before and after training. FDCL falls; AMCL is measured
against the hardest keys of a moving queue, which get harder as the embedding
groups the patterns, so its value can rise late in training.

Run: ``.venv/bin/python examples/demo_synthetic.py`` (``--epochs``, ``--warmup``,
``--samples``, ``--seed`` are optional).
"""

from __future__ import annotations

import argparse
import math

import torch
import torch.nn.functional as F
from sklearn.metrics import adjusted_rand_score
from torch import Tensor, nn
from tqdm import tqdm

from longtail_contrast import (
    AMCLLoss,
    CosineMomentumSchedule,
    EvolvingFeatureClustering,
    FDCLLoss,
    MomentumEncoder,
)

PATTERNS = ("lane keeping", "hard braking", "lane change", "sharp turn", "hard acceleration")
FREQUENCIES = (0.70, 0.12, 0.09, 0.06, 0.03)
STEPS = 20
DT = 0.5


def synthetic_trajectories(num: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``(num, STEPS, 2)`` agent-centric positions (heading +x) and ``(num,)`` pattern labels."""
    labels = torch.multinomial(
        torch.tensor(FREQUENCIES), num, replacement=True, generator=generator
    )

    def uniform(low: float, high: float) -> Tensor:
        return low + (high - low) * torch.rand(num, 1, generator=generator)

    time = torch.arange(STEPS, dtype=torch.float32) * DT
    after = (time.unsqueeze(0) - uniform(1.0, 6.0)).clamp(min=0)  # time since the manoeuvre began
    is_pattern = [(labels == c).unsqueeze(1) for c in range(len(PATTERNS))]
    acceleration = uniform(-0.3, 0.3) + torch.where(
        is_pattern[1], uniform(-8, -4) * (after > 0), 0.0
    )
    acceleration = acceleration + torch.where(is_pattern[4], uniform(2.5, 5) * (after > 0), 0.0)
    yaw_rate = uniform(-0.02, 0.02) + torch.where(
        is_pattern[3], uniform(0.3, 0.7) * (after > 0), 0.0
    )
    yaw_rate = yaw_rate * torch.where(torch.rand(num, 1, generator=generator) < 0.5, -1.0, 1.0)
    offset = uniform(-3.8, -3.2) * torch.where(torch.rand(num, 1, generator=generator) < 0.5, -1, 1)
    lateral = torch.where(is_pattern[2], offset * torch.sigmoid(uniform(2, 4) * (after - 1.5)), 0.0)

    velocity = (uniform(4, 16) + torch.cumsum(acceleration * DT, dim=1)).clamp(min=0)
    heading = torch.cumsum(yaw_rate * DT, dim=1)
    step = torch.stack([velocity * heading.cos(), velocity * heading.sin()], dim=-1) * DT
    positions = torch.cumsum(step, dim=1)
    positions[..., 1] += lateral
    positions = positions - positions[:, :1]
    return positions, labels


def augment(trajectories: Tensor, generator: torch.Generator) -> Tensor:
    """A jittered, slightly shifted and rescaled view."""
    noise = 0.1 * torch.randn(trajectories.shape, generator=generator)
    shift = 0.5 * (torch.rand(trajectories.shape[0], 1, 2, generator=generator) - 0.5)
    scale = 1 + 0.02 * torch.randn(trajectories.shape[0], 1, 1, generator=generator)
    return trajectories * scale + shift + noise


def nearest_centroid_accuracy(embeddings: Tensor, labels: Tensor) -> list[float]:
    """Per-pattern accuracy of assigning each embedding to its nearest class mean (cosine)."""
    embeddings = F.normalize(embeddings, dim=1)
    centroids = torch.stack([embeddings[labels == c].mean(0) for c in range(len(PATTERNS))])
    predicted = (embeddings @ F.normalize(centroids, dim=1).T).argmax(1)
    return [float((predicted[labels == c] == c).float().mean()) for c in range(len(PATTERNS))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--samples", type=int, default=4000)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fdcl-weight", type=float, default=0.1, help="lambda_3 (paper: 0.1)")
    parser.add_argument("--warmup", type=int, default=2, help="epochs before EFC clusters")
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)

    trajectories, labels = synthetic_trajectories(args.samples, generator)
    # standardise every (step, coordinate) so the encoder sees differences between agents
    mean, std = trajectories.mean(0), trajectories.std(0).clamp(min=1.0)  # metres

    def standardise(x: Tensor) -> Tensor:
        return (x - mean) / std

    encoder = nn.Sequential(nn.Flatten(), nn.Linear(2 * STEPS, 128), nn.ReLU(), nn.Linear(128, 32))
    # The paper's 0.95 -> 0.999 suits ~10^5 steps; a run of a few hundred steps needs a
    # shorter EMA window, or the key encoder freezes while the online one still moves.
    schedule = CosineMomentumSchedule(base=0.9, final=0.99, total=args.epochs)
    key_encoder = MomentumEncoder(encoder, schedule)
    amcl = AMCLLoss(dim=32, queue_size=1024, num_negatives=128)
    fdcl = FDCLLoss()
    efc = EvolvingFeatureClustering(args.samples, 32, num_clusters=len(PATTERNS),
                                    warmup_epochs=args.warmup, recluster_every=2)  # fmt: skip
    optimizer = torch.optim.Adam(encoder.parameters(), lr=1e-3)
    steps_per_epoch = math.ceil(args.samples / args.batch_size)
    lr_schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimizer, args.epochs * steps_per_epoch
    )

    with torch.no_grad():
        before = nearest_centroid_accuracy(encoder(standardise(trajectories)), labels)
    counts = [int((labels == c).sum()) for c in range(len(PATTERNS))]
    print("patterns:", ", ".join(f"{p} {n}" for p, n in zip(PATTERNS, counts, strict=True)))
    for epoch in range(args.epochs):
        order = torch.randperm(args.samples, generator=generator)
        totals = {"amcl": 0.0, "fdcl": 0.0}
        progress = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}", leave=False)
        for step in progress:
            batch = order[step * args.batch_size : (step + 1) * args.batch_size]
            view_a = standardise(augment(trajectories[batch], generator))
            view_b = standardise(augment(trajectories[batch], generator))
            query_a, query_b = encoder(view_a), encoder(view_b)
            key_b = key_encoder(view_b)
            loss_amcl = amcl(query_a, key_b, indices=batch)
            efc.update(query_a.detach(), batch)
            pseudo_labels = efc.labels(batch)  # -1 until the first clustering
            loss_fdcl = fdcl(torch.stack([query_a, query_b], dim=1), pseudo_labels)
            loss = loss_amcl + args.fdcl_weight * loss_fdcl
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            lr_schedule.step()
            key_encoder.update(epoch + (step + 1) / steps_per_epoch)
            totals["amcl"] += loss_amcl.item()
            totals["fdcl"] += loss_fdcl.item()
        amcl_mean = totals["amcl"] / steps_per_epoch
        fdcl_mean = totals["fdcl"] / steps_per_epoch
        clustered = efc.recluster_if_due(epoch + 1)
        agreement = adjusted_rand_score(labels, efc.labels(torch.arange(args.samples)))
        print(
            f"epoch {epoch + 1:2d}  AMCL {amcl_mean:.4f}  FDCL {fdcl_mean:.4f}  "
            f"total {amcl_mean + args.fdcl_weight * fdcl_mean:.4f}  "
            f"momentum {key_encoder.schedule(epoch + 1):.4f}"
            + (f"  EFC re-clustered: ARI vs patterns {agreement:.3f}" if clustered else "")
        )
    with torch.no_grad():
        after = nearest_centroid_accuracy(encoder(standardise(trajectories)), labels)
    print(
        "AMCL is measured against the hardest keys of a moving queue: as the embedding groups\n"
        "the patterns, those keys get harder, so its value need not fall while FDCL and the\n"
        "per-pattern accuracy below improve."
    )
    print("nearest-centroid accuracy per pattern (before -> after):")
    for pattern, a, b in zip(PATTERNS, before, after, strict=True):
        print(f"  {pattern:18s} {a:.3f} -> {b:.3f}")


if __name__ == "__main__":
    main()
