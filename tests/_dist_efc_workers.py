"""The EFC scenarios' workers and shared data for ``test_distributed_efc.py``.

Spawned like those of ``_dist_workers.py`` (whose `entry` finds them here), with batches
generated from ``(scenario seed, rank, epoch, call)`` so that the parent regenerates what every
rank saw. The library is imported lazily, inside the workers.
"""

from __future__ import annotations

from typing import Any

import torch
from _blobs import EFC_BUFFERS
from _dist_workers import seeded_generator

# --------------------------------------------------------------------------------------------
# EFC: bank, clustering and labels (scenario b)
# --------------------------------------------------------------------------------------------

EFC_NUM_SAMPLES = 44  # indices 40..43 are never seen
EFC_DIM = 4
EFC_CLUSTERS = 3
EFC_EPOCHS = 5  # warm-up 1, every 1: re-clusters at epochs 1..4
EFC_SEED = 5
EFC_MOVED = (0, 1, 2)  # these samples change blob from epoch 3 on
EFC_CENTERS = torch.tensor(
    [[6.0, 0.0, 0.0, 0.0], [0.0, 6.0, 0.0, 0.0], [0.0, 0.0, 6.0, 0.0]], dtype=torch.float32
)
# Two update calls per epoch; rank 1's second call shares 20..23 with rank 0's second call (rank
# 1's rows must win) and holds 35 twice (its last row must win). Batch sizes differ per rank.
EFC_CALL_INDICES = (
    (list(range(0, 14)), list(range(24, 34))),
    (list(range(14, 24)), [20, 21, 22, 23, 34, 35, 36, 37, 38, 39, 35]),
)


def efc_blob(index: torch.Tensor, epoch: int) -> torch.Tensor:
    """Ground-truth blob of each sample at ``epoch``."""
    blob = index % EFC_CLUSTERS
    if epoch >= 3:
        moved = torch.isin(index, torch.tensor(EFC_MOVED))
        blob = torch.where(moved, (blob + 1) % EFC_CLUSTERS, blob)
    return blob


def efc_batch(rank: int, epoch: int, call: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Features and indices rank ``rank`` writes in update call ``call`` of ``epoch``."""
    indices = torch.tensor(EFC_CALL_INDICES[rank][call], dtype=torch.long)
    generator = seeded_generator(EFC_SEED, rank, epoch, call)
    noise = 0.1 * torch.randn(indices.shape[0], EFC_DIM, generator=generator)
    return EFC_CENTERS[efc_blob(indices, epoch)] + noise, indices


def make_efc(backend: str) -> Any:
    """Every rank holds the whole bank and rank 0 clusters it (``sharded=False``)."""
    from longtail_contrast.clustering import EvolvingFeatureClustering

    return EvolvingFeatureClustering(
        EFC_NUM_SAMPLES,
        EFC_DIM,
        num_clusters=EFC_CLUSTERS,
        warmup_epochs=1,
        recluster_every=1,
        backend=backend,
        niter=20,
        seed=0,
        sharded=False,
    )


def efc_snapshot(efc: Any) -> dict[str, Any]:
    return {
        "buffers": {name: getattr(efc, name).clone() for name in EFC_BUFFERS},
        "state_dict": {name: value.clone() for name, value in efc.state_dict().items()},
        "labels": efc.labels(torch.arange(efc.num_samples)).clone(),
    }


def efc_worker(rank: int, backends: tuple[str, ...]) -> dict[str, Any]:
    """Each backend in turn (one spawn for all): `efc_run` of this rank."""
    return {backend: efc_run(rank, backend) for backend in backends}


def efc_run(rank: int, backend: str) -> dict[str, Any]:
    """Update the bank with this rank's data and re-cluster, epoch after epoch."""
    if backend == "faiss":
        import faiss

        faiss.omp_set_num_threads(1)
    efc = make_efc(backend)
    epochs = []
    for epoch in range(EFC_EPOCHS):
        for call in range(len(EFC_CALL_INDICES[rank])):
            efc.update(*efc_batch(rank, epoch, call))
        clustered = efc.recluster_if_due(epoch)
        epochs.append({"clustered": bool(clustered), **efc_snapshot(efc)})
    return {"epochs": epochs}


# --------------------------------------------------------------------------------------------
# EFC with a sharded bank: distributed k-means on 2 and 4 ranks (scenario e)
# --------------------------------------------------------------------------------------------

SHARD_NUM_SAMPLES = 50  # blocks of 25 (2 ranks) or 13 (4 ranks); rows 39.. are never written
SHARD_WRITTEN = 39  # so the last block of 4 ranks, [39, 50), never holds a seen row
SHARD_EPOCHS = 4  # warm-up 1, every 1: clusters at epochs 1..3
SHARD_CALLS = 6  # update calls per epoch
SHARD_BATCH = (7, 3, 0, 5)  # rows per call of each rank: uneven, and rank 2 writes none
SHARD_SETTINGS = {  # world size -> the bank's dtype and k-means restarts
    2: {"bank_dtype": torch.float32, "n_init": 1},
    4: {"bank_dtype": torch.float16, "n_init": 2},
}


def shard_batch(world: int, rank: int, epoch: int, call: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Features and indices rank ``rank`` of ``world`` writes in call ``call`` of ``epoch``:
    indices drawn with repetition, so duplicates occur within a rank and across ranks."""
    generator = seeded_generator(61, world, rank, epoch, call)
    indices = torch.randint(SHARD_WRITTEN, (SHARD_BATCH[rank],), generator=generator)
    noise = 0.3 * torch.randn(indices.shape[0], EFC_DIM, generator=generator)
    return EFC_CENTERS[efc_blob(indices, epoch)] + noise, indices


def make_sharded_efc(world: int, sharded: bool | None = None, backend: str = "auto") -> Any:
    """EFC with the defaults under torch.distributed (sharded, backend "auto" = torch)."""
    from longtail_contrast.clustering import EvolvingFeatureClustering

    return EvolvingFeatureClustering(
        SHARD_NUM_SAMPLES, EFC_DIM, num_clusters=EFC_CLUSTERS, warmup_epochs=1, recluster_every=1,
        seed=3, sharded=sharded, backend=backend, **SHARD_SETTINGS[world],
    )  # fmt: skip


def shard_worker(rank: int, world: int) -> dict[str, Any]:
    """Train the schedule, then a checkpoint round trip and a load of another rank's state."""
    efc = make_sharded_efc(world)
    epochs = []
    for epoch in range(SHARD_EPOCHS):
        for call in range(SHARD_CALLS):
            efc.update(*shard_batch(world, rank, epoch, call))
        clustered = efc.recluster_if_due(epoch)
        epochs.append({"clustered": bool(clustered), **efc_snapshot(efc)})
    state = {name: value.clone() for name, value in efc.state_dict().items()}
    restored = make_sharded_efc(world)
    restored.load_state_dict(state)
    other = {name: value.clone() for name, value in state.items()}
    other["shard_layout"] = torch.tensor([(rank + 1) % world, world])
    try:
        make_sharded_efc(world).load_state_dict(other)
        other_rank_error = ""
    except RuntimeError as error:
        other_rank_error = str(error)
    try:
        make_sharded_efc(world, backend="faiss")
        faiss_error = ""
    except ValueError as error:
        faiss_error = str(error)
    return {
        "faiss_error": faiss_error,
        "epochs": epochs,
        "shard": (efc.shard_start, efc.bank.shape[0]),
        "bank_bytes": efc.bank.numel() * efc.bank.element_size(),
        "state": state,
        "restored": {name: value.clone() for name, value in restored.state_dict().items()},
        "other_rank_error": other_rank_error,
    }


# ---------------------------------------------------------------- k-means++ seeding, sharded


SEEDING_SIZES = (3, 4000)  # rank 0 holds a few points, rank 1 almost all of them


def seeding_points() -> torch.Tensor:
    """Long-tailed blobs, the global rows in rank order."""
    generator = seeded_generator(11)
    total = sum(SEEDING_SIZES)
    centres = 6 * torch.randn(5, 8, generator=generator)
    shares = torch.tensor([2.0**-c for c in range(5)])
    truth = torch.multinomial(shares, total, replacement=True, generator=generator)
    return centres[truth] + torch.randn(total, 8, generator=generator)


def seeding_worker(rank: int) -> dict[str, Any]:
    from longtail_contrast.kmeans import Points, seed_centroids

    rows = seeding_points()
    start = sum(SEEDING_SIZES[:rank])
    block = rows[start : start + SEEDING_SIZES[rank]]
    points = Points(block, sharded=True)
    return {"centroids": seed_centroids(points, 5, torch.Generator().manual_seed(7))}
