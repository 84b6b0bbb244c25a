"""EvolvingFeatureClustering: its constructor (state, argument checks) and bank updates."""

from __future__ import annotations

import pytest
import torch
from _blobs import EFC_BUFFERS as BUFFERS

from longtail_contrast import EvolvingFeatureClustering

# ---------------------------------------------------------------------------- construction


def test_new_module_has_empty_state() -> None:
    efc = EvolvingFeatureClustering(7, 3, num_clusters=4)
    assert efc.bank.shape == (7, 3)
    assert efc.bank.dtype == torch.float32
    assert efc.seen.dtype == torch.bool
    assert not efc.seen.any()
    assert efc.assignments.dtype == torch.int32  # every rank holds all labels: 4 bytes each
    assert torch.equal(efc.assignments, torch.full((7,), -1, dtype=torch.int32))
    assert efc.centroids.shape == (4, 3)
    assert efc.centroids.dtype == torch.float32
    assert efc.centroid_valid.dtype == torch.bool
    assert efc.centroid_valid.shape == (4,)
    assert not efc.centroid_valid.any()
    assert efc.stability_history.dtype == torch.float64
    assert efc.stability_history.shape == (0,)
    assert efc.cluster_epochs.dtype == torch.int64
    assert efc.cluster_epochs.shape == (0,)
    assert efc.last_epoch.shape == ()
    assert int(efc.last_epoch) == -1
    assert efc.num_clusterings == 0
    assert efc.stability == []


def test_all_state_is_in_persistent_buffers() -> None:
    assert set(BUFFERS) <= set(EvolvingFeatureClustering(7, 3).state_dict())


def test_bank_dtype_sets_the_dtype_of_the_bank() -> None:
    efc = EvolvingFeatureClustering(7, 3, bank_dtype=torch.float16)
    assert efc.bank.dtype == torch.float16
    assert efc.centroids.dtype == torch.float32


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"num_samples": 0}, "num_samples"),
        ({"num_samples": -3}, "num_samples"),
        ({"dim": 0}, "dim"),
        ({"num_clusters": 0}, "num_clusters"),
        ({"warmup_epochs": -1}, "warmup_epochs"),
        ({"recluster_every": 0}, "recluster_every"),
        ({"recluster_every": -5}, "recluster_every"),
        ({"niter": 0}, "niter"),
        ({"n_init": 0}, "n_init"),
        ({"backend": "sklearn"}, "backend"),
    ],
)
def test_invalid_constructor_argument_raises_naming_it(kwargs: dict, name: str) -> None:
    arguments = {"num_samples": 10, "dim": 3, **kwargs}
    with pytest.raises(ValueError, match=name):
        EvolvingFeatureClustering(**arguments)


# ---------------------------------------------------------------------------- update


def test_update_writes_rows_at_their_indices_and_marks_them_seen() -> None:
    efc = EvolvingFeatureClustering(6, 2)
    features = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    efc.update(features, torch.tensor([4, 0, 2]))
    assert torch.equal(efc.bank[[4, 0, 2]], features)
    assert torch.equal(efc.seen, torch.tensor([True, False, True, False, True, False]))


def test_update_overwrites_earlier_rows() -> None:
    efc = EvolvingFeatureClustering(3, 2)
    efc.update(torch.ones(3, 2), torch.arange(3))
    efc.update(torch.full((1, 2), 7.0), torch.tensor([1]))
    assert torch.equal(efc.bank, torch.tensor([[1.0, 1.0], [7.0, 7.0], [1.0, 1.0]]))


def test_update_stores_detached_rows() -> None:
    efc = EvolvingFeatureClustering(4, 3)
    features = torch.randn(4, 3, requires_grad=True)
    efc.update(features * 2, torch.arange(4))
    assert not efc.bank.requires_grad
    assert efc.bank.grad_fn is None
    assert torch.equal(efc.bank, (features * 2).detach())


def test_update_does_not_mutate_its_inputs() -> None:
    efc = EvolvingFeatureClustering(10, 3)
    features = torch.randn(5, 3)
    indices = torch.tensor([9, 0, 3, 3, 1])
    features_before, indices_before = features.clone(), indices.clone()
    efc.update(features, indices)
    assert torch.equal(features, features_before)
    assert torch.equal(indices, indices_before)


def test_duplicate_indices_in_one_call_last_write_wins() -> None:
    efc = EvolvingFeatureClustering(5, 2)
    features = torch.arange(10, dtype=torch.float32).reshape(5, 2)
    efc.update(features, torch.tensor([3, 3, 1, 3, 1]))
    assert torch.equal(efc.bank[3], features[3])
    assert torch.equal(efc.bank[1], features[4])


def test_duplicate_indices_in_a_large_batch_last_write_wins() -> None:
    generator = torch.Generator().manual_seed(0)
    efc = EvolvingFeatureClustering(8, 4)
    indices = torch.randint(0, 8, (4096,), generator=generator)
    features = torch.randn(4096, 4, generator=generator)
    efc.update(features, indices)
    for index in range(8):
        last = int(torch.nonzero(indices == index).max())
        assert torch.equal(efc.bank[index], features[last]), index


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_update_rejects_non_finite_features(bad: float) -> None:
    efc = EvolvingFeatureClustering(4, 2)
    features = torch.zeros(2, 2)
    features[1, 0] = bad
    with pytest.raises(ValueError, match="features"):
        efc.update(features, torch.tensor([0, 1]))


@pytest.mark.parametrize("shape", [(3,), (3, 4), (3, 1, 2), (3, 1)])
def test_update_rejects_features_that_are_not_n_by_dim(shape: tuple[int, ...]) -> None:
    efc = EvolvingFeatureClustering(4, 2)
    with pytest.raises(ValueError, match="features"):
        efc.update(torch.zeros(shape), torch.tensor([0, 1, 2]))


def test_update_rejects_indices_of_another_length_than_features() -> None:
    efc = EvolvingFeatureClustering(4, 2)
    with pytest.raises(ValueError, match=r"features|indices"):
        efc.update(torch.zeros(3, 2), torch.tensor([0, 1]))


def test_update_rejects_indices_that_are_not_one_dimensional() -> None:
    efc = EvolvingFeatureClustering(4, 2)
    with pytest.raises(ValueError, match="indices"):
        efc.update(torch.zeros(2, 2), torch.tensor([[0], [1]]))


@pytest.mark.parametrize("bad_index", [-1, 4, 100])
def test_update_rejects_indices_out_of_range(bad_index: int) -> None:
    efc = EvolvingFeatureClustering(4, 2)
    with pytest.raises(ValueError, match="indices"):
        efc.update(torch.zeros(2, 2), torch.tensor([0, bad_index]))


def test_update_accepts_int32_indices() -> None:
    efc = EvolvingFeatureClustering(4, 2)
    features = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    efc.update(features, torch.tensor([3, 1], dtype=torch.int32))
    assert torch.equal(efc.bank[[3, 1]], features)
    assert torch.equal(efc.seen, torch.tensor([False, True, False, True]))


def test_update_rejects_float_indices_with_type_error() -> None:
    efc = EvolvingFeatureClustering(4, 2)
    with pytest.raises(TypeError, match="indices"):
        efc.update(torch.zeros(2, 2), torch.tensor([0.0, 1.0]))
