"""EFC re-clustering of a large bank against sklearn's and faiss's k-means.

Run: ``bash scripts/bench.sh`` (or ``python benchmarks/bench_efc.py`` in the project venv).
A 1,000,000 x 64 bank of 5 Gaussian blobs of long-tailed sizes is clustered into 5 clusters
with 20 iterations by our EFC (default backend, and the torch backend), by
``sklearn.cluster.KMeans(n_init=1, algorithm="lloyd", max_iter=20)`` and by ``faiss.Kmeans``
trained on all points. Prints one line per comparison (medians) with the ARI against the truth.
"""

from __future__ import annotations

import argparse
import math

import faiss
import numpy as np
import torch
from _timing import interleaved_medians, report
from sklearn.cluster import KMeans
from sklearn.metrics import adjusted_rand_score

from longtail_contrast import EvolvingFeatureClustering


def blobs(num: int, dim: int, clusters: int, seed: int) -> tuple[torch.Tensor, np.ndarray]:
    """Long-tailed Gaussian blobs: cluster c holds a share proportional to 2^-c."""
    generator = torch.Generator().manual_seed(seed)
    shares = torch.tensor([2.0**-c for c in range(clusters)])
    truth = torch.multinomial(shares / shares.sum(), num, replacement=True, generator=generator)
    centres = 6 * torch.randn(clusters, dim, generator=generator)
    points = centres[truth] + torch.randn(num, dim, generator=generator)
    return points, truth.numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--num", type=int, default=1_000_000)
    parser.add_argument("--dim", type=int, default=64)
    parser.add_argument("--clusters", type=int, default=5)
    parser.add_argument("--niter", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    points, truth = blobs(args.num, args.dim, args.clusters, seed=0)
    points_np = points.numpy()

    def make_efc(
        backend: str, bank_dtype: torch.dtype = torch.float32
    ) -> EvolvingFeatureClustering:
        efc = EvolvingFeatureClustering(
            args.num, args.dim, num_clusters=args.clusters, warmup_epochs=0, recluster_every=1,
            backend=backend,
            niter=args.niter, bank_dtype=bank_dtype,
        )  # fmt: skip
        efc.update(points, torch.arange(args.num))
        return efc

    efc_default = make_efc("faiss")
    efc_torch = make_efc("torch")
    efc_half = make_efc("faiss", torch.float16)
    results: dict[str, np.ndarray] = {}

    def ours() -> None:
        efc_default.recluster()

    def ours_torch() -> None:
        efc_torch.recluster()

    def sklearn_kmeans() -> None:
        model = KMeans(
            args.clusters, n_init=1, algorithm="lloyd", max_iter=args.niter, random_state=0
        )
        results["sklearn"] = model.fit_predict(points_np)

    def faiss_all_points() -> None:
        kmeans = faiss.Kmeans(
            args.dim, args.clusters, niter=args.niter, seed=0,
            max_points_per_centroid=math.ceil(args.num / args.clusters) + 1,
        )  # fmt: skip
        kmeans.train(points_np)
        results["faiss"] = kmeans.index.search(points_np, 1)[1][:, 0]

    print(
        f"EFC re-clustering: {args.num} x {args.dim} bank, {args.clusters} clusters, "
        f"{args.niter} iterations, torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    t_faiss, t_sklearn = interleaved_medians(faiss_all_points, sklearn_kmeans, args.repeats, 1)
    t_ours, t_faiss_again = interleaved_medians(ours, faiss_all_points, args.repeats, 1)
    t_torch, _ = interleaved_medians(ours_torch, ours, args.repeats, 1)
    fastest = min(t_sklearn, t_faiss, t_faiss_again)
    all_rows = torch.arange(args.num)

    def ari(labels: np.ndarray | torch.Tensor) -> float:
        return adjusted_rand_score(truth, np.asarray(labels))

    ari_ours = ari(efc_default.labels(all_rows))
    ari_torch = ari(efc_torch.labels(all_rows))
    print(
        f"ARI vs truth: ours (faiss) {ari_ours:.4f} | ours (torch) {ari_torch:.4f} | "
        f"sklearn {ari(results['sklearn']):.4f} | faiss {ari(results['faiss']):.4f}"
    )
    report(
        "EFC recluster (default backend) vs sklearn KMeans", t_ours, t_sklearn, "sklearn", "<= 1.0"
    )
    report(
        "EFC recluster (default backend) vs faiss.Kmeans on all points",
        t_ours,
        t_faiss_again,
        "faiss",
        "<= 1.0",
    )
    report(
        "EFC recluster (default backend) vs the fastest baseline",
        t_ours,
        fastest,
        "fastest",
        "<= 1.0",
    )
    report(
        "EFC recluster (torch backend) vs the fastest baseline",
        t_torch,
        fastest,
        "fastest",
        "<= 1.0",
    )
    efc_half.recluster()
    for name, efc in (("float32", efc_default), ("float16", efc_half)):
        print(
            f"bank memory ({name}): {efc.bank.numel() * efc.bank.element_size() / 2**20:.0f} MiB, "
            f"ARI vs truth {ari(efc.labels(all_rows)):.4f}"
        )


if __name__ == "__main__":
    main()
