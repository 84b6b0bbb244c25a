"""EvolvingFeatureClustering: when it re-clusters, and saving, restoring and resuming."""

from __future__ import annotations

from collections.abc import Iterable

import pytest
import torch
from _blobs import EFC_BUFFERS as BUFFERS
from _blobs import make_blobs
from _efc_banks import (
    BACKENDS,
    EQUAL_SIZES,
    all_labels,
    clustered,
    loose_module,
    run_loose_epochs,
)
from torch import Tensor

from longtail_contrast import EvolvingFeatureClustering


def fired_epochs(efc: EvolvingFeatureClustering, epochs: Iterable[int]) -> list[int]:
    """Call ``step`` for each epoch; return the epochs at which it re-clustered."""
    return [epoch for epoch in epochs if efc.recluster_if_due(epoch)]


def cloned_state(efc: EvolvingFeatureClustering) -> dict[str, Tensor]:
    return {name: value.clone() for name, value in efc.state_dict().items()}


def assert_same_state(a: dict[str, Tensor], b: dict[str, Tensor]) -> None:
    assert set(a) == set(b)
    for name in a:
        assert a[name].dtype == b[name].dtype, name
        assert torch.equal(a[name], b[name]), name


# ---------------------------------------------------------------------------- schedule


def test_schedule_fires_at_warmup_and_every_period_after() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=5)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert fired_epochs(efc, range(41)) == [10, 15, 20, 25, 30, 35, 40]


def test_cluster_epochs_and_last_epoch_record_the_schedule() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=5)
    efc.update(torch.randn(50, 2), torch.arange(50))
    fired = fired_epochs(efc, range(41))
    assert efc.cluster_epochs.tolist() == fired
    assert int(efc.last_epoch) == 40
    assert efc.num_clusterings == len(fired)


def test_every_none_clusters_once_after_warmup_and_freezes() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=None)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert fired_epochs(efc, range(41)) == [10]


def test_every_none_still_clusters_once_when_the_first_step_after_warmup_is_late() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=None)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert fired_epochs(efc, [3, 13, 14, 20]) == [13]


def test_step_before_warmup_does_not_fire() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=1)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert fired_epochs(efc, range(10)) == []
    assert efc.num_clusterings == 0


def test_step_twice_in_the_same_epoch_fires_once() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=5)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert fired_epochs(efc, [10, 10, 15, 15, 15]) == [10, 15]


def test_step_before_any_update_does_not_fire_and_changes_nothing() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=5)
    before = cloned_state(efc)
    assert not efc.recluster_if_due(10)
    assert_same_state(cloned_state(efc), before)


def test_step_fires_once_samples_are_seen_in_an_epoch_that_had_none() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=5)
    assert not efc.recluster_if_due(10)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert efc.recluster_if_due(10)


def test_step_off_schedule_returns_false_and_changes_nothing() -> None:
    efc = EvolvingFeatureClustering(50, 2, num_clusters=2, warmup_epochs=10, recluster_every=5)
    efc.update(torch.randn(50, 2), torch.arange(50))
    assert efc.recluster_if_due(10)
    efc.update(torch.randn(50, 2), torch.arange(50))
    before = cloned_state(efc)
    assert not efc.recluster_if_due(12)
    assert_same_state(cloned_state(efc), before)


# ---------------------------------------------------------------------------- checkpoints


def test_state_dict_round_trip_restores_every_buffer() -> None:
    trained = loose_module()
    run_loose_epochs(trained, range(23))
    assert trained.num_clusterings == 4
    fresh = loose_module()
    fresh.load_state_dict(trained.state_dict())
    assert_same_state(cloned_state(fresh), cloned_state(trained))
    for name in BUFFERS:
        assert torch.equal(getattr(fresh, name), getattr(trained, name)), name


def test_restored_module_reports_the_same_labels_stability_and_sizes() -> None:
    trained = loose_module()
    run_loose_epochs(trained, range(23))
    fresh = loose_module()
    fresh.load_state_dict(trained.state_dict())
    assert torch.equal(all_labels(fresh), all_labels(trained))
    assert fresh.stability == trained.stability
    assert fresh.num_clusterings == trained.num_clusterings
    assert torch.equal(fresh.cluster_sizes, trained.cluster_sizes)


def test_loading_an_earlier_checkpoint_restores_its_shorter_history() -> None:
    efc = loose_module()
    run_loose_epochs(efc, range(11))
    early = cloned_state(efc)
    run_loose_epochs(efc, range(11, 31))
    assert efc.num_clusterings == 6
    efc.load_state_dict(early)
    assert efc.num_clusterings == 1
    assert efc.stability == []
    assert efc.cluster_epochs.tolist() == [10]
    assert_same_state(cloned_state(efc), early)


@pytest.mark.parametrize("backend", BACKENDS)
def test_resuming_from_a_checkpoint_matches_never_stopping(backend: str) -> None:
    uninterrupted = loose_module(backend)
    uninterrupted_history = run_loose_epochs(uninterrupted, range(31))

    interrupted = loose_module(backend)
    run_loose_epochs(interrupted, range(18))
    checkpoint = cloned_state(interrupted)
    del interrupted
    resumed = loose_module(backend)
    resumed.load_state_dict(checkpoint)
    resumed_history = run_loose_epochs(resumed, range(18, 31))

    assert len(resumed_history) == 4  # epochs 18, 22, 26, 30
    for a, b in zip(uninterrupted_history[-4:], resumed_history, strict=True):
        assert torch.equal(a, b)
    assert torch.equal(resumed.centroids, uninterrupted.centroids)
    assert resumed.stability == uninterrupted.stability
    assert_same_state(cloned_state(resumed), cloned_state(uninterrupted))


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_first_clustering_numbers_clusters_by_decreasing_size(backend: str) -> None:
    features, _, _ = make_blobs((40, 300, 10, 120), dim=4, seed=3)
    efc = clustered(features, backend=backend, num_clusters=4)
    sizes = efc.cluster_sizes.tolist()
    assert sizes == sorted(sizes, reverse=True) == [300, 120, 40, 10]


def test_recluster_of_an_empty_bank_raises_and_changes_nothing() -> None:
    efc = EvolvingFeatureClustering(6, 2)
    before = cloned_state(efc)
    with pytest.raises(ValueError, match="nothing to cluster"):
        efc.recluster(3)
    assert_same_state(cloned_state(efc), before)


def test_a_checkpoint_from_before_sharding_loads_as_one_whole_bank() -> None:
    efc = EvolvingFeatureClustering(6, 2, warmup_epochs=0)
    efc.update(torch.randn(6, 2), torch.arange(6))
    efc.recluster(0)
    old = {k: v for k, v in efc.state_dict().items() if k != "shard_layout"}
    old["assignments"] = old["assignments"].long()  # int64 then
    restored = EvolvingFeatureClustering(6, 2, warmup_epochs=0)
    restored.load_state_dict(old)
    assert torch.equal(restored.labels(torch.arange(6)), efc.labels(torch.arange(6)))
    assert restored.assignments.dtype == torch.int32


@pytest.mark.parametrize(
    ("bank_dtype", "expected"),
    [(torch.float32, "faiss"), (torch.float16, "torch"), (torch.bfloat16, "torch")],
)
def test_auto_keeps_a_low_precision_bank_the_only_copy(
    bank_dtype: torch.dtype, expected: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``backend="auto"`` in one process on the CPU: faiss (a float32 copy of the rows) for a
    float32 bank only; a float16 or bfloat16 bank goes the chunked torch way."""
    from longtail_contrast import clustering

    used = []
    for name in ("kmeans_faiss", "lloyd"):
        original = getattr(clustering, name)

        def spy(*args: object, _name: str = name, _original: object = original) -> object:
            used.append(_name)
            return _original(*args)  # type: ignore[operator]

        monkeypatch.setattr(clustering, name, spy)
    features, _, _ = make_blobs(EQUAL_SIZES, dim=4, seed=0)
    efc = clustered(features, backend="auto", num_clusters=5, bank_dtype=bank_dtype)
    assert used == [{"faiss": "kmeans_faiss", "torch": "lloyd"}[expected]]
    assert int(efc.cluster_sizes.sum()) == sum(EQUAL_SIZES)
