"""EFC under DDP: the bank written in rank order, then sharded over 2 and 4 ranks; the
clustering, its checkpoint and its seeding equal to one process's.

Each scenario spawns its gloo processes once (module-scoped fixtures, `_dist_harness.spawn`);
several tests then read what the ranks saved, against one process fed the concatenated batches
in rank order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import _dist_efc_workers as workers
import pytest
import torch
from _dist_harness import WORLD, assert_identical, identical, spawn

pytestmark = pytest.mark.distributed


EFC_BACKENDS = ("faiss", "torch")


@pytest.fixture(scope="module")
def efc_all_results(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    """Both backends share one spawn."""
    return spawn(tmp_path_factory.mktemp("efc"), "efc_worker", EFC_BACKENDS)


@pytest.fixture(scope="module", params=EFC_BACKENDS)
def efc_backend(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="module")
def efc_results(efc_backend: str, efc_all_results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [result[efc_backend] for result in efc_all_results]


@pytest.fixture(scope="module")
def efc_reference(efc_backend: str) -> list[dict[str, Any]]:
    """One process fed every update call's rows concatenated in rank order."""
    efc = workers.make_efc(efc_backend)
    epochs = []
    for epoch in range(workers.EFC_EPOCHS):
        for call in range(len(workers.EFC_CALL_INDICES[0])):
            parts = [workers.efc_batch(r, epoch, call) for r in range(WORLD)]
            efc.update(*(torch.cat(tensors) for tensors in zip(*parts, strict=True)))
        clustered = efc.recluster_if_due(epoch)
        epochs.append({"clustered": bool(clustered), **workers.efc_snapshot(efc)})
    return epochs


def test_efc_state_is_identical_on_every_rank(efc_results: list[dict]) -> None:
    for epoch in range(workers.EFC_EPOCHS):
        snapshots = [result["epochs"][epoch] for result in efc_results]
        assert snapshots[1]["clustered"] == snapshots[0]["clustered"]
        assert snapshots[1]["state_dict"].keys() == snapshots[0]["state_dict"].keys()
        for group in ("buffers", "state_dict"):
            for name, value in snapshots[0][group].items():
                assert_identical(snapshots[1][group][name], value, f"epoch {epoch}: {name}")
        assert_identical(snapshots[1]["labels"], snapshots[0]["labels"], f"epoch {epoch}: labels")


def test_efc_bank_is_written_in_rank_order_last_write_wins(efc_results: list[dict]) -> None:
    for epoch in range(workers.EFC_EPOCHS):
        expected = torch.zeros(workers.EFC_NUM_SAMPLES, workers.EFC_DIM)
        seen = torch.zeros(workers.EFC_NUM_SAMPLES, dtype=torch.bool)
        for call in range(len(workers.EFC_CALL_INDICES[0])):
            for rank in range(WORLD):
                features, indices = workers.efc_batch(rank, epoch, call)
                for row, index in zip(features, indices.tolist(), strict=True):
                    expected[index] = row
                    seen[index] = True
        for rank, result in enumerate(efc_results):
            buffers = result["epochs"][epoch]["buffers"]
            assert_identical(buffers["seen"], seen, f"epoch {epoch}: rank {rank} seen")
            torch.testing.assert_close(buffers["bank"][seen], expected[seen], rtol=0, atol=0)


def test_efc_matches_single_process_fed_the_concatenation(
    efc_results: list[dict], efc_reference: list[dict]
) -> None:
    exact = ("bank", "seen", "assignments", "centroid_valid", "cluster_epochs", "last_epoch")
    for epoch, reference in enumerate(efc_reference):
        for rank, result in enumerate(efc_results):
            snapshot = result["epochs"][epoch]
            where = f"epoch {epoch}, rank {rank}"
            assert snapshot["clustered"] == reference["clustered"], where
            assert_identical(snapshot["labels"], reference["labels"], f"{where}: labels")
            for name in exact:
                assert_identical(
                    snapshot["buffers"][name], reference["buffers"][name], f"{where}: {name}"
                )
            for name in ("centroids", "stability_history"):  # k-means threads may differ by ulps
                torch.testing.assert_close(
                    snapshot["buffers"][name],
                    reference["buffers"][name],
                    rtol=1e-5,
                    atol=1e-5,
                    equal_nan=True,
                    msg=lambda m, where=where, name=name: f"{where}: {name}: {m}",
                )


def test_efc_clusters_the_blobs_after_warm_up(efc_results: list[dict]) -> None:
    """The scenario is meaningful: re-clustering from epoch 1, the labels follow the blobs."""
    assert [snapshot["clustered"] for snapshot in efc_results[0]["epochs"]] == [
        epoch >= 1 for epoch in range(workers.EFC_EPOCHS)
    ]
    indices = torch.arange(workers.EFC_NUM_SAMPLES)
    for epoch, snapshot in enumerate(efc_results[0]["epochs"]):
        labels = snapshot["labels"]
        seen = snapshot["buffers"]["seen"]
        assert not bool(seen[40:].any())
        assert bool((labels[~seen] == -1).all())
        if epoch == 0:
            assert bool((labels == -1).all())
            continue
        blob = workers.efc_blob(indices[seen], epoch)
        same_label = labels[seen][:, None] == labels[seen][None, :]
        same_blob = blob[:, None] == blob[None, :]
        assert torch.equal(same_label, same_blob), f"epoch {epoch}"
        assert bool((labels[seen] >= 0).all())


# ---------------------------------------------------------------- (e) EFC, sharded bank


SHARD_WORLDS = (2, 4)


@pytest.fixture(scope="module", params=SHARD_WORLDS)
def shard_world(request: pytest.FixtureRequest) -> int:
    return request.param


@pytest.fixture(scope="module")
def shard_results(shard_world: int, tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    out = tmp_path_factory.mktemp(f"shard{shard_world}")
    return spawn(out, "shard_worker", shard_world, world=shard_world)


@pytest.fixture(scope="module")
def shard_reference(shard_world: int) -> list[dict[str, Any]]:
    """One process, unsharded, fed every call's rows concatenated in rank order."""
    efc = workers.make_sharded_efc(shard_world, sharded=False)
    epochs = []
    for epoch in range(workers.SHARD_EPOCHS):
        for call in range(workers.SHARD_CALLS):
            parts = [workers.shard_batch(shard_world, r, epoch, call) for r in range(shard_world)]
            efc.update(*(torch.cat(tensors) for tensors in zip(*parts, strict=True)))
        clustered = efc.recluster_if_due(epoch)
        epochs.append({"clustered": bool(clustered), **workers.efc_snapshot(efc)})
    return epochs


GLOBAL_STATE = ("assignments", "centroids", "centroid_valid", "stability_history",
                "cluster_epochs", "last_epoch")  # fmt: skip


def test_sharded_scenario_has_duplicates_empty_batches_and_ranks_without_rows(
    shard_world: int, shard_results: list[dict]
) -> None:
    indices = [
        torch.cat([workers.shard_batch(shard_world, r, 0, c)[1] for c in range(6)])
        for r in range(shard_world)
    ]
    everything = torch.cat(indices)
    assert everything.unique().numel() < everything.numel()  # duplicates
    assert len({len(part) for part in indices}) == shard_world  # uneven batches
    last = shard_results[-1]["epochs"][-1]["buffers"]["seen"]
    assert (not bool(last.any())) == (shard_world == 4)  # 4 ranks: the last block stays empty
    if shard_world == 4:
        assert indices[2].numel() == 0  # a rank that never writes


def test_sharded_state_is_identical_on_every_rank(shard_results: list[dict]) -> None:
    for epoch in range(workers.SHARD_EPOCHS):
        first = shard_results[0]["epochs"][epoch]
        assert first["clustered"] == (epoch >= 1)
        for rank, result in enumerate(shard_results[1:], start=1):
            snapshot = result["epochs"][epoch]
            assert snapshot["clustered"] == first["clustered"]
            for name in GLOBAL_STATE:
                assert_identical(
                    snapshot["buffers"][name], first["buffers"][name], f"{epoch}/{rank}: {name}"
                )
            assert_identical(snapshot["labels"], first["labels"], f"{epoch}/{rank}: labels")


def test_sharded_clustering_equals_one_process_clustering_the_same_rows(
    shard_results: list[dict], shard_reference: list[dict]
) -> None:
    for epoch, reference in enumerate(shard_reference):
        for rank, result in enumerate(shard_results):
            snapshot, where = result["epochs"][epoch], f"epoch {epoch}, rank {rank}"
            assert snapshot["clustered"] == reference["clustered"], where
            assert_identical(snapshot["labels"], reference["labels"], f"{where}: labels")
            for name in ("assignments", "centroid_valid", "cluster_epochs", "last_epoch"):
                expected = reference["buffers"][name]
                assert_identical(snapshot["buffers"][name], expected, f"{where}: {name}")
            for name in ("centroids", "stability_history"):  # float64 sums in another order
                torch.testing.assert_close(
                    snapshot["buffers"][name], reference["buffers"][name], rtol=1e-6, atol=1e-6
                )
            start, rows = result["shard"]
            for name in ("bank", "seen"):  # this rank's block of the single-process bank
                expected = reference["buffers"][name][start : start + rows]
                assert_identical(snapshot["buffers"][name], expected, f"{where}: {name}")
    final = shard_reference[-1]
    assert bool((final["labels"][: workers.SHARD_WRITTEN] >= 0).all())
    assert len(final["buffers"]["stability_history"]) == 2  # re-clustered twice after the first


def test_sharded_blocks_cover_the_bank_once_within_the_memory_bound(
    shard_world: int, shard_results: list[dict]
) -> None:
    shards = [result["shard"] for result in shard_results]
    assert [start for start, _ in shards] == [
        sum(n for _, n in shards[:r]) for r in range(len(shards))
    ]
    assert sum(rows for _, rows in shards) == workers.SHARD_NUM_SAMPLES
    itemsize = torch.empty(
        0, dtype=workers.SHARD_SETTINGS[shard_world]["bank_dtype"]
    ).element_size()
    single = workers.SHARD_NUM_SAMPLES * workers.EFC_DIM * itemsize
    bound = {2: 0.55, 4: 0.3}[shard_world]
    assert max(result["bank_bytes"] for result in shard_results) <= bound * single


def test_sharded_checkpoint_round_trips_per_rank_and_refuses_another_rank(
    shard_world: int, shard_results: list[dict]
) -> None:
    for rank, result in enumerate(shard_results):
        assert result["restored"].keys() == result["state"].keys()
        for name, value in result["state"].items():
            assert_identical(result["restored"][name], value, f"rank {rank}: {name}")
        assert_identical(
            result["state"]["shard_layout"], torch.tensor([rank, shard_world]), "layout"
        )
        assert "backend='faiss' clusters in one process" in result["faiss_error"]
        message = result["other_rank_error"]
        assert f"block {(rank + 1) % shard_world} of a bank sharded over {shard_world}" in message
        assert "resume on the same world size" in message


def test_sharded_seeding_equals_one_process_bit_for_bit(tmp_path: Path) -> None:
    """k-means++ draws in the global order: with rank 0 holding 3 points and rank 1 the
    other 4,000, every rank's centroids equal one process's seeding of all the rows."""
    from longtail_contrast.kmeans import Points, seed_centroids

    results = spawn(tmp_path / "seeding", "seeding_worker")
    expected = seed_centroids(Points(workers.seeding_points()), 5, torch.Generator().manual_seed(7))
    for rank, result in enumerate(results):
        assert identical(result["centroids"], expected), rank
