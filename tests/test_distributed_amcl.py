"""AMCL under DDP: the negative queue synchronised over ranks with unequal batches, its
losses and gradients equal to one process's.

Each scenario spawns its gloo processes once (module-scoped fixtures, `_dist_harness.spawn`);
several tests then read what the ranks saved, against one process fed the concatenated batches
in rank order.
"""

from __future__ import annotations

from typing import Any

import _dist_workers as workers
import pytest
import torch
from _dist_harness import LOSS_TOL, WORLD, assert_identical, rank_slices, spawn

pytestmark = pytest.mark.distributed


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
