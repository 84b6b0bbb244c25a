"""Multi-process behaviour: every rank holds the same state, equal to one process fed the
concatenated batches in rank order.

Each scenario spawns two gloo processes once (module-scoped fixtures); several tests then read
what the ranks saved. The workers live in ``_dist_workers.py`` (spawned children import them by
name); the single-process references are computed here, in the parent, from the same seeds.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import _dist_workers as workers
import pytest
import torch
import torch.multiprocessing as mp

from longtail_contrast import distributed as ltd

pytestmark = pytest.mark.distributed

WORLD = workers.WORLD_SIZE
SPAWN_TIMEOUT_S = 120
LOSS_TOL = {"rtol": 1e-5, "atol": 1e-6}


# ---------------------------------------------------------------------------- harness


def spawn(out_dir: Path, worker_name: str, *args: Any, world: int = WORLD) -> list[dict[str, Any]]:
    """Run ``workers.<worker_name>(rank, *args)`` on ``world`` gloo ranks; their results by rank."""
    out_dir.mkdir(parents=True, exist_ok=True)
    init_method = f"file://{out_dir / 'rendezvous'}"
    context = mp.spawn(
        workers.entry,
        args=(world, worker_name, init_method, str(out_dir), args),
        nprocs=world,
        join=False,
    )
    deadline = time.monotonic() + SPAWN_TIMEOUT_S
    while not context.join(timeout=0.5):  # re-raises a worker's exception with its traceback
        if time.monotonic() > deadline:
            for process in context.processes:
                if process.is_alive():
                    process.terminate()
            pytest.fail(f"{worker_name} did not finish within {SPAWN_TIMEOUT_S} s (deadlock?)")
    return [torch.load(out_dir / f"rank{r}.pt", weights_only=True) for r in range(world)]


def identical(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Same dtype, shape and values, bit for bit (NaN matches NaN)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.is_floating_point:
        return torch.equal(a.isnan(), b.isnan()) and torch.equal(
            a.nan_to_num(0.0), b.nan_to_num(0.0)
        )
    return torch.equal(a, b)


def assert_identical(a: torch.Tensor, b: torch.Tensor, what: str) -> None:
    assert identical(a, b), f"{what} differs:\n{a}\n{b}"


def rank_slices(batches: tuple[int, ...]) -> list[slice]:
    starts = [sum(batches[:r]) for r in range(len(batches))]
    return [slice(start, start + size) for start, size in zip(starts, batches, strict=True)]


# ---------------------------------------------------------------------------- (d) helpers


def test_helpers_are_identities_without_a_process_group() -> None:
    assert ltd.world_size() == 1
    assert ltd.rank() == 0
    x = torch.randn(3, 2)
    assert torch.equal(ltd.gather_concat(x), x)
    leaf = x.clone().requires_grad_(True)
    gathered = ltd.gather_with_grad(leaf)
    assert torch.equal(gathered, x)
    (gathered * 3.0).sum().backward()
    assert torch.equal(leaf.grad, torch.full_like(x, 3.0))
    y = x.clone()
    assert ltd.broadcast_(y, src=0) is y
    assert torch.equal(y, x)


@pytest.fixture(scope="module")
def helpers_results(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    return spawn(tmp_path_factory.mktemp("helpers"), "helpers_worker")


def test_world_size_and_rank_inside_a_process_group(helpers_results: list[dict]) -> None:
    assert [r["world_size"] for r in helpers_results] == [WORLD] * WORLD
    assert [r["rank"] for r in helpers_results] == list(range(WORLD))


def test_gather_concat_concatenates_unequal_lengths_in_rank_order(
    helpers_results: list[dict],
) -> None:
    lengths = workers.helper_lengths()
    expected = torch.cat([workers.helper_rows(r, lengths[r]) for r in range(WORLD)])
    expected_long = torch.cat([torch.arange(lengths[r]) + 1000 * r for r in range(WORLD)])
    expected_empty_rank = torch.cat([workers.helper_rows(r, 2 * r) for r in range(WORLD)])
    for rank, result in enumerate(helpers_results):
        assert_identical(result["gather_concat"], expected, f"rank {rank} gather_concat")
        assert_identical(result["gather_concat_long"], expected_long, f"rank {rank} int64 gather")
        assert_identical(
            result["gather_concat_empty_rank"], expected_empty_rank, f"rank {rank} empty rank"
        )
        assert result["gather_concat_requires_grad"] is False  # no-grad gather


def test_gather_with_grad_concatenates_and_sums_the_gradient_over_ranks(
    helpers_results: list[dict],
) -> None:
    lengths = workers.helper_lengths()
    total = sum(lengths)
    expected = torch.cat([workers.helper_rows(r, lengths[r]) for r in range(WORLD)])
    # every rank's loss is <gathered, upstream_r>: rank r's rows get the sum of the upstreams
    upstream_sum = sum(workers.helper_upstream(r, total) for r in range(WORLD))
    for rank, (result, rows) in enumerate(zip(helpers_results, rank_slices(lengths), strict=True)):
        assert_identical(result["gather_with_grad"], expected, f"rank {rank} gather_with_grad")
        assert result["gather_with_grad_requires_grad"] is True
        torch.testing.assert_close(result["gather_with_grad_grad"], upstream_sum[rows])


def test_broadcast_copies_the_source_rank_in_place(helpers_results: list[dict]) -> None:
    for src in (0, 1):
        expected = torch.full((2, workers.HELPER_WIDTH), float(src)) + torch.arange(
            workers.HELPER_WIDTH
        )
        for rank, result in enumerate(helpers_results):
            assert_identical(result[f"broadcast_{src}"], expected, f"rank {rank}, src {src}")
            assert result[f"broadcast_{src}_in_place"] is True


# ---------------------------------------------------------------------------- (a) AMCL queue


@pytest.fixture(scope="module")
def amcl_results(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    """Scenarios (a) and (c) share one spawn."""
    return spawn(tmp_path_factory.mktemp("amcl"), "amcl_worker")


@pytest.fixture(scope="module")
def amcl_queue_results(amcl_results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [result["queue"] for result in amcl_results]


@pytest.fixture(scope="module")
def amcl_queue_reference() -> list[dict[str, Any]]:
    """One process fed every step's batches concatenated in rank order."""
    loss_fn = workers.make_amcl()
    steps = []
    for step in range(workers.AMCL_STEPS):
        batch = workers.amcl_concatenated(
            step, workers.AMCL_BATCH, workers.AMCL_DIM, workers.AMCL_SEED
        )
        losses = loss_fn(batch.query, batch.key, indices=batch.indices, valid=batch.mask)
        steps.append({"losses": losses.detach().clone(), "queue": workers.queue_state(loss_fn)})
    return steps


def test_scenario_wraps_the_queue_with_unequal_batches(amcl_queue_reference: list) -> None:
    assert workers.AMCL_BATCH[0] != workers.AMCL_BATCH[1]
    enqueued = workers.AMCL_STEPS * sum(workers.AMCL_BATCH) - WORLD  # the masked step drops 2
    assert enqueued > 3 * workers.AMCL_QUEUE_SIZE
    final = amcl_queue_reference[-1]["queue"]
    assert int(final["count"]) == workers.AMCL_QUEUE_SIZE
    assert int(final["ptr"]) == enqueued % workers.AMCL_QUEUE_SIZE


def test_amcl_queues_are_bit_identical_on_every_rank(amcl_queue_results: list[dict]) -> None:
    for step in range(workers.AMCL_STEPS):
        queues = [result["steps"][step]["queue"] for result in amcl_queue_results]
        for name, value in queues[0].items():
            for rank in range(1, WORLD):
                assert_identical(queues[rank][name], value, f"step {step}: rank {rank} {name}")


def test_amcl_queue_equals_single_process_queue_fed_the_concatenation(
    amcl_queue_results: list[dict], amcl_queue_reference: list[dict]
) -> None:
    for step, reference in enumerate(amcl_queue_reference):
        for rank, result in enumerate(amcl_queue_results):
            queue = result["steps"][step]["queue"]
            for name, value in reference["queue"].items():
                assert_identical(queue[name], value, f"step {step}: rank {rank} {name}")


def test_amcl_queue_holds_the_newest_valid_normalised_keys_in_rank_order(
    amcl_queue_results: list[dict],
) -> None:
    history_keys, history_indices = [], []
    for step in range(workers.AMCL_STEPS):
        for rank in range(WORLD):  # rank 0's rows first, then rank 1's
            batch = workers.amcl_batch(
                rank, step, workers.AMCL_BATCH[rank], workers.AMCL_DIM, workers.AMCL_SEED
            )
            history_keys.append(torch.nn.functional.normalize(batch.key[batch.mask], dim=1))
            history_indices.append(batch.indices[batch.mask])
        keys = torch.cat(history_keys)[-workers.AMCL_QUEUE_SIZE :]
        indices = torch.cat(history_indices)[-workers.AMCL_QUEUE_SIZE :]
        for rank, result in enumerate(amcl_queue_results):
            queue = result["steps"][step]["queue"]
            assert_identical(queue["contents_indices"], indices, f"step {step}: rank {rank}")
            torch.testing.assert_close(queue["contents_keys"], keys, rtol=1e-6, atol=1e-7)


def test_amcl_per_sample_losses_equal_single_process_losses_of_own_rows(
    amcl_queue_results: list[dict], amcl_queue_reference: list[dict]
) -> None:
    """Also at step 0, where the negatives are the other keys of the global batch."""
    slices = rank_slices(workers.AMCL_BATCH)
    for step, reference in enumerate(amcl_queue_reference):
        for rank, result in enumerate(amcl_queue_results):
            losses = result["steps"][step]["losses"]
            assert losses.shape == (workers.AMCL_BATCH[rank],)
            torch.testing.assert_close(
                losses,
                reference["losses"][slices[rank]],
                **LOSS_TOL,
                msg=lambda m, step=step, rank=rank: f"step {step}, rank {rank}: {m}",
            )
    masked = amcl_queue_reference[workers.AMCL_MASKED_STEP]["losses"]
    assert int((masked == 0).sum()) == WORLD  # the invalid rows give 0, the valid ones do not


# ---------------------------------------------------------------------------- (c) gradients


@pytest.fixture(scope="module")
def grad_results(amcl_results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [result["grad"] for result in amcl_results]


@pytest.fixture(scope="module")
def grad_reference() -> dict[str, Any]:
    """One process, mean loss over the concatenated batch, same steps as the workers."""
    loss_fn = workers.make_amcl(
        queue_size=workers.GRAD_QUEUE_SIZE,
        num_negatives=workers.GRAD_NUM_NEGATIVES,
        reduction="mean",
    )
    per_sample = workers.make_amcl(
        queue_size=workers.GRAD_QUEUE_SIZE,
        num_negatives=workers.GRAD_NUM_NEGATIVES,
        reduction="none",
    )
    batches = (workers.GRAD_BATCH,) * WORLD
    leaf_steps = []
    for step in range(workers.GRAD_LEAF_STEPS):
        batch = workers.amcl_concatenated(step, batches, workers.AMCL_DIM, workers.GRAD_SEED)
        losses = per_sample(batch.query, batch.key, indices=batch.indices, enqueue=False)
        query = batch.query.clone().requires_grad_(True)
        count = len(loss_fn.queue)
        loss_fn(query, batch.key, indices=batch.indices).backward()
        per_sample.queue.load_state_dict(loss_fn.queue.state_dict())
        leaf_steps.append({"losses": losses.detach(), "grad": query.grad, "count": count})
    model = workers.grad_model()
    parts = [workers.grad_model_batch(r) for r in range(WORLD)]
    inputs, keys, indices = (torch.cat(tensors) for tensors in zip(*parts, strict=True))
    losses = per_sample(model(inputs).detach(), keys, indices=indices, enqueue=False)
    loss_fn(model(inputs), keys, indices=indices).backward()
    return {
        "leaf_steps": leaf_steps,
        "ddp_losses": losses.detach(),
        "ddp_grads": {name: p.grad for name, p in model.named_parameters()},
    }


def test_gradient_scenario_uses_empty_then_filled_queues(grad_reference: dict) -> None:
    counts = [step["count"] for step in grad_reference["leaf_steps"]]
    assert counts[0] == 0
    assert all(count > workers.GRAD_NUM_NEGATIVES for count in counts[1:])
    assert counts[-1] == workers.GRAD_QUEUE_SIZE


def test_amcl_local_mean_loss_covers_only_own_queries(
    grad_results: list[dict], grad_reference: dict
) -> None:
    slices = rank_slices((workers.GRAD_BATCH,) * WORLD)
    for rank, result in enumerate(grad_results):
        for step, reference in enumerate(grad_reference["leaf_steps"]):
            assert result["leaf_steps"][step]["count"] == reference["count"]
            torch.testing.assert_close(
                result["leaf_steps"][step]["loss"],
                reference["losses"][slices[rank]].mean(),
                **LOSS_TOL,
            )
        torch.testing.assert_close(
            result["ddp_loss"], grad_reference["ddp_losses"][slices[rank]].mean(), **LOSS_TOL
        )


def test_amcl_leaf_gradient_is_world_size_times_single_process_gradient(
    grad_results: list[dict], grad_reference: dict
) -> None:
    slices = rank_slices((workers.GRAD_BATCH,) * WORLD)
    for step, reference in enumerate(grad_reference["leaf_steps"]):
        for rank, result in enumerate(grad_results):
            torch.testing.assert_close(
                result["leaf_steps"][step]["grad"],
                WORLD * reference["grad"][slices[rank]],
                **LOSS_TOL,
                msg=lambda m, step=step, rank=rank: f"step {step}, rank {rank}: {m}",
            )


def test_amcl_ddp_averaged_gradient_equals_single_process_gradient(
    grad_results: list[dict], grad_reference: dict
) -> None:
    for rank, result in enumerate(grad_results):
        assert result["ddp_grads"].keys() == grad_reference["ddp_grads"].keys()
        for name, expected in grad_reference["ddp_grads"].items():
            torch.testing.assert_close(
                result["ddp_grads"][name],
                expected,
                **LOSS_TOL,
                msg=lambda m, name=name, rank=rank: f"rank {rank}, {name}: {m}",
            )
    for name, value in grad_results[0]["queue"].items():
        assert_identical(grad_results[1]["queue"][name], value, f"queue {name}")


# ---------------------------------------------------------------------------- (b) EFC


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


# ------------------------------------------------------------------ LongTailObjective + DDP


@pytest.fixture(scope="module")
def objective_results(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    return spawn(tmp_path_factory.mktemp("objective"), "objective_ddp_worker")


def test_objective_trains_under_ddp_without_unused_parameters(objective_results: list) -> None:
    """Steps without attributes and with a rank holding no valid agent ran under DDP with
    find_unused_parameters=False, and every rank ended with the same state."""
    first, second = objective_results
    for name in ("queue", "queue_indices", "assignments", "encoder", "heads"):
        assert identical(first[name], second[name]), name
    # the bank is sharded: each rank holds its own block of rows
    assert (first["shard_start"], second["shard_start"]) == (0, first["bank"].shape[0])
    total = workers.OBJECTIVE_AGENTS * 2 * 4
    assert first["bank"].shape[0] + second["bank"].shape[0] == total
    held = set(first["queue_indices"].tolist())
    assert set(range(36, 48)) <= held  # both ranks' keys of the last step
    assert not held & set(range(30, 36))  # rank 1 had no valid agent at step 2


def test_sharded_seeding_equals_one_process_bit_for_bit(tmp_path: Path) -> None:
    """k-means++ draws in the global order: with rank 0 holding 3 points and rank 1 the
    other 4,000, every rank's centroids equal one process's seeding of all the rows."""
    from longtail_contrast.kmeans import Points, seed_centroids

    results = spawn(tmp_path / "seeding", "seeding_worker")
    expected = seed_centroids(Points(workers.seeding_points()), 5, torch.Generator().manual_seed(7))
    for rank, result in enumerate(results):
        assert identical(result["centroids"], expected), rank
