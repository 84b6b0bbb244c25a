"""EFC at Argoverse 2 scale: re-clustering an 8,000,000 x 128 float16 bank (C = 5, 20 iterations)
in one process and sharded over 2 gloo ranks of this machine, next to faiss on the same rows.

Run: ``python benchmarks/bench_efc_scale.py`` (``--rows`` / ``--dim`` for other sizes) on an idle
machine. The bank holds long-tailed Gaussian blobs, generated chunk by chunk from seeds, so every
configuration clusters the same rows. Printed per configuration: the re-clustering's seconds
(`EvolvingFeatureClustering.recluster`, k-means++ seeding included), its peak resident memory
above what the process held before (the bank and the interpreter) as a multiple of the bank's
bytes, and a digest of the labels, which must be the same everywhere. The one-process labels
are compared (ARI, points moved) with Lloyd's algorithm computed in float64 throughout from the
same seeds. faiss is timed as EFC's ``backend="faiss"`` on the same rows and seeds (k-means++
seeding and the float32 copy it clusters included, as in ours), its copy counted in its memory.
First, the user's path in a fresh process: the defaults but ``bank_dtype=torch.float16``, the
bank filled through ``update`` in chunks of 500,000 rows, then ``recluster_if_due``, with its
peak resident memory counted from before the bank was allocated.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import tempfile
import threading
import time
from datetime import timedelta
from pathlib import Path

import torch

from longtail_contrast import EvolvingFeatureClustering
from longtail_contrast.kmeans import Points, seed_centroids
from longtail_contrast.metrics import adjusted_rand_index

CLUSTERS, NITER, GENERATION_ROWS = 5, 20, 100_000


class PeakMemory:
    """Peak resident bytes of this process while the block runs, sampled every 5 ms."""

    def __enter__(self) -> PeakMemory:
        self.before = self.peak = _resident()
        self._running = True
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        while self._running:
            self.peak = max(self.peak, _resident())
            time.sleep(0.005)

    def __exit__(self, *exc: object) -> None:
        self._running = False
        self._thread.join()
        self.peak = max(self.peak, _resident())


def _resident() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def generated(first: int, rows: int, dim: int) -> torch.Tensor:
    """Global rows ``first`` … of the bank (``first`` a multiple of ``GENERATION_ROWS``): the
    chunk ``k = first // GENERATION_ROWS`` of long-tailed blobs, from seed ``1 + k``."""
    centres = 4 * torch.randn(CLUSTERS, dim, generator=torch.Generator().manual_seed(0))
    shares = torch.tensor([2.0**-c for c in range(CLUSTERS)])
    generator = torch.Generator().manual_seed(1 + first // GENERATION_ROWS)
    count = min(GENERATION_ROWS, rows - first)
    truth = torch.multinomial(shares, count, replacement=True, generator=generator)
    return centres[truth] + torch.randn(count, dim, generator=generator)


def fill(efc: EvolvingFeatureClustering, rows: int, dim: int) -> None:
    """Write this EFC's block of the bank, chunk by chunk (`generated`)."""
    start, stop = efc.shard_start, efc.shard_start + efc.bank.shape[0]
    if start % GENERATION_ROWS:
        raise ValueError(f"a rank's block must start at a multiple of {GENERATION_ROWS}")
    for first in range(start, stop, GENERATION_ROWS):
        block = generated(first, rows, dim)
        efc.bank[first - start : first - start + len(block)] = block.to(efc.bank.dtype)
    efc.seen.fill_(True)  # written directly: `update` would all-gather every rank's rows


def labels_digest(efc: EvolvingFeatureClustering) -> str:
    """A digest of the labels, the same wherever the same rows got the same labels."""
    return hashlib.sha256(efc.assignments.numpy().tobytes()).hexdigest()[:16]


def make(rows: int, dim: int) -> EvolvingFeatureClustering:
    return EvolvingFeatureClustering(
        rows, dim, num_clusters=CLUSTERS, warmup_epochs=0, niter=NITER, backend="torch",
        bank_dtype=torch.float16,
    )  # fmt: skip


def timed_recluster(efc: EvolvingFeatureClustering) -> dict[str, float | str]:
    with PeakMemory() as memory:
        start = time.perf_counter()
        efc.recluster(0)
        seconds = time.perf_counter() - start
    bank = efc.bank.numel() * efc.bank.element_size()
    digest = labels_digest(efc)
    return {
        "seconds": seconds,
        "bank_gib": bank / 2**30,
        "peak_over_bank": (memory.peak - memory.before) / bank + 1.0,
        "labels": digest,
        "sizes": str(efc.cluster_sizes.tolist()),
    }


def rank_main(rank: int, world: int, rows: int, dim: int, folder: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo", init_method=f"file://{folder}/rendezvous", rank=rank, world_size=world,
        timeout=timedelta(minutes=10),
    )  # fmt: skip
    efc = make(rows, dim)
    fill(efc, rows, dim)
    dist.barrier()
    result = timed_recluster(efc)
    dist.destroy_process_group()
    Path(folder, f"rank{rank}.json").write_text(json.dumps(result))


def user_path_main(_: int, rows: int, dim: int, threads: int, folder: str) -> None:
    """(In a fresh process) the path a user takes: the defaults but ``bank_dtype=float16``
    (``backend="auto"``), the bank filled through `update` in chunks of 500,000 rows, then
    `recluster_if_due`; the re-clustering's seconds and the peak resident memory through it, counted
    from before the bank was allocated."""
    torch.set_num_threads(threads)
    before = _resident()
    efc = EvolvingFeatureClustering(rows, dim, num_clusters=CLUSTERS, warmup_epochs=1,
                                    niter=NITER, bank_dtype=torch.float16)  # fmt: skip
    # the same rows as every other configuration (`fill`), handed to `update` in chunks
    for first in range(0, rows, 500_000):
        starts = range(first, min(rows, first + 500_000), GENERATION_ROWS)
        features = torch.cat([generated(start, rows, dim) for start in starts])
        efc.update(features, torch.arange(first, first + len(features)))
    del features
    with PeakMemory() as memory:
        start = time.perf_counter()
        assert efc.recluster_if_due(1)
        seconds = time.perf_counter() - start
    bank = efc.bank.numel() * efc.bank.element_size()
    result = {"seconds": seconds, "bank_gib": bank / 2**30, "labels": labels_digest(efc),
              "peak_gib": (memory.peak - before) / 2**30,
              "sizes": str(efc.cluster_sizes.tolist())}  # fmt: skip
    Path(folder, "user.json").write_text(json.dumps(result))


def float64_lloyd(points: Points, seed_value: int) -> torch.Tensor:
    """``(n,)`` labels of Lloyd's algorithm computed in float64 throughout from EFC's k-means++
    seeds (`seed_centroids` with its generator): the reference that the fast path's labels are
    compared with. An empty cluster keeps its centroid (none empties on these blobs)."""
    centroids = seed_centroids(points, CLUSTERS, torch.Generator().manual_seed(seed_value)).double()
    labels = torch.empty(points.count, dtype=torch.long)
    for _ in range(NITER + 1):  # NITER updates, then the final assignment
        sums = torch.zeros_like(centroids)
        counts = torch.zeros(CLUSTERS, dtype=torch.float64)
        for where, chunk in points.chunks():
            rows = chunk.double()
            labels[where] = nearest = torch.cdist(rows, centroids).argmin(1)
            sums.index_add_(0, nearest, rows)
            counts += torch.bincount(nearest, minlength=CLUSTERS)
        filled = counts > 0
        centroids[filled] = sums[filled] / counts[filled].unsqueeze(1)
    return labels


def relabelled(labels: torch.Tensor, reference: torch.Tensor) -> int:
    """Points outside the reference cluster that most of their cluster falls into."""
    table = torch.zeros(CLUSTERS, CLUSTERS, dtype=torch.long)
    table.index_put_((labels.long(), reference.long()), torch.ones_like(labels, dtype=torch.long),
                     accumulate=True)  # fmt: skip
    return int(labels.numel() - table.amax(1).sum())


def line(name: str, result: dict) -> str:
    return (
        f"{name}: {result['seconds']:.1f} s, bank {result['bank_gib']:.2f} GiB per process, "
        f"peak {result['peak_over_bank']:.2f}x the bank, labels {result['labels']} "
        f"{result['sizes']}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=8_000_000)
    parser.add_argument("--dim", type=int, default=128)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-faiss", action="store_true")
    args = parser.parse_args()
    if args.rows % (2 * GENERATION_ROWS):
        raise SystemExit(f"--rows must be a multiple of {2 * GENERATION_ROWS}")

    with tempfile.TemporaryDirectory() as folder:  # 2 ranks first, before this process grows
        torch.multiprocessing.spawn(rank_main, args=(2, args.rows, args.dim, folder), nprocs=2)
        ranks = [json.loads(Path(folder, f"rank{r}.json").read_text()) for r in range(2)]
        spawn_args = (args.rows, args.dim, args.threads, folder)
        torch.multiprocessing.spawn(user_path_main, args=spawn_args, nprocs=1)
        user = json.loads(Path(folder, "user.json").read_text())
    allowed = 1.5 * user["bank_gib"] + 1.0
    print(
        f"default path (update in chunks of 500,000, then recluster_if_due; backend='auto'), "
        f"{args.threads} threads: {user['seconds']:.1f} s, peak through it "
        f"{user['peak_gib']:.2f} GiB above the process before the bank (goal <= 1.5x the bank "
        f"+ 1 GiB = {allowed:.2f} GiB), labels {user['labels']} {user['sizes']}",
        flush=True,
    )

    torch.set_num_threads(args.threads)
    efc = make(args.rows, args.dim)
    fill(efc, args.rows, args.dim)
    single = timed_recluster(efc)
    print(line(f"one process, {args.threads} threads", single), flush=True)
    for rank, result in enumerate(ranks):
        print(line(f"2 gloo ranks, 1 thread each: rank {rank}", result), flush=True)
    slowest = max(result["seconds"] for result in ranks)
    same = all(result["labels"] == single["labels"] for result in ranks)
    print(
        f"2 ranks / one process: time ratio {slowest / single['seconds']:.2f}; labels identical "
        f"on every rank and to one process: {same}",
        flush=True,
    )

    torch_labels = efc.assignments.clone()
    reference = float64_lloyd(Points(efc.bank, efc.seen), efc.seed)
    print(
        f"labels against Lloyd in float64 from the same seeds (float64 distances, sums from "
        f"every point each iteration): ARI {adjusted_rand_index(torch_labels, reference):.6f}, "
        f"{relabelled(torch_labels, reference):,} of {args.rows:,} points in another cluster",
        flush=True,
    )
    if not args.no_faiss:
        import faiss

        faiss.omp_set_num_threads(args.threads)
        efc.backend = "faiss"  # the same rows and seeds; faiss clusters a float32 copy
        with_faiss = timed_recluster(efc)
        ari = adjusted_rand_index(efc.assignments, torch_labels)
        print(
            line(f"backend='faiss', {args.threads} threads", with_faiss)
            + f"; time ratios to faiss: one process "
            f"{single['seconds'] / with_faiss['seconds']:.2f}, "
            f"the default path {user['seconds'] / with_faiss['seconds']:.2f}; ARI with our "
            f"labels {ari:.4f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
