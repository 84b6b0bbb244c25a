"""The distributed helpers (`longtail_contrast.distributed`), with and without a process
group, and `LongTailObjective` under DDP.

Each scenario spawns its gloo processes once (module-scoped fixtures, `_dist_harness.spawn`);
several tests then read what the ranks saved, against one process fed the concatenated batches
in rank order.
"""

from __future__ import annotations

from typing import Any

import _dist_workers as workers
import pytest
import torch
from _dist_harness import WORLD, assert_identical, identical, rank_slices, spawn

from longtail_contrast import distributed as ltd

pytestmark = pytest.mark.distributed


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
