"""EvolvingFeatureClustering: a memory bank, k-means on a schedule, stable pseudo-label ids."""

from __future__ import annotations

from collections.abc import Iterable
from itertools import pairwise

import pytest
import torch
from _blobs import EFC_BUFFERS as BUFFERS
from _blobs import LONG_TAILED_SIZES, ari, make_blobs
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor

from longtail_contrast import EvolvingFeatureClustering
from longtail_contrast.plots import plot_stability

BACKENDS = ("faiss", "torch")
EQUAL_SIZES = (200, 200, 200, 200, 200)


def clustered(
    features: Tensor,
    *,
    backend: str,
    num_clusters: int,
    seed: int = 0,
    niter: int = 20,
    n_init: int = 1,
    bank_dtype: torch.dtype = torch.float32,
) -> EvolvingFeatureClustering:
    """A module whose bank holds ``features`` (row i at index i), clustered once at epoch 0."""
    num_samples, dim = features.shape
    efc = EvolvingFeatureClustering(
        num_samples,
        dim,
        num_clusters=num_clusters,
        warmup_epochs=0,
        recluster_every=1,
        backend=backend,
        niter=niter,
        n_init=n_init,
        seed=seed,
        bank_dtype=bank_dtype,
    )
    efc.update(features, torch.arange(num_samples))
    assert efc.recluster_if_due(0)
    return efc


def all_labels(efc: EvolvingFeatureClustering) -> Tensor:
    return efc.labels(torch.arange(efc.bank.shape[0]))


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


def loose_epoch_batch(epoch: int, num_samples: int = 300, dim: int = 4) -> tuple[Tensor, Tensor]:
    """Deterministic per-epoch features of overlapping, drifting blobs for some of the samples.

    Epoch e writes a random half of the first 150 + 10 e samples, so samples keep arriving until
    epoch 15. The blobs overlap, so the k-means result depends on its initialisation: runs agree
    only if every random choice is reproduced.
    """
    centres = torch.Generator().manual_seed(7)
    base = torch.randn(3, dim, generator=centres) * 3.0
    members = torch.arange(num_samples) % 3
    generator = torch.Generator().manual_seed(1000 + epoch)
    features = base[members] + 0.05 * epoch + torch.randn(num_samples, dim, generator=generator)
    available = min(num_samples, 150 + 10 * epoch)
    indices = torch.randperm(available, generator=generator)[: available // 2]
    return features[indices], indices


def run_loose_epochs(efc: EvolvingFeatureClustering, epochs: Iterable[int]) -> list[Tensor]:
    """Update then step for each epoch; return the labels after each clustering."""
    history = []
    for epoch in epochs:
        efc.update(*loose_epoch_batch(epoch))
        if efc.recluster_if_due(epoch):
            history.append(all_labels(efc))
    return history


def loose_module(backend: str = "torch") -> EvolvingFeatureClustering:
    return EvolvingFeatureClustering(
        300, 4, num_clusters=4, warmup_epochs=10, recluster_every=4, backend=backend, seed=3
    )


@st.composite
def blob_layouts(draw: st.DrawFn) -> tuple[list[int], int, int]:
    """(sizes, dim, seed): 2-6 blobs of 5-60 points in 2-8 dimensions."""
    num_blobs = draw(st.integers(2, 6))
    sizes = draw(st.lists(st.integers(5, 60), min_size=num_blobs, max_size=num_blobs))
    dim = draw(st.integers(2, 8))
    seed = draw(st.integers(0, 2**16))
    return sizes, dim, seed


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


# ---------------------------------------------------------------------------- labels


def test_labels_are_minus_one_before_the_first_clustering() -> None:
    efc = EvolvingFeatureClustering(30, 2, num_clusters=3, warmup_epochs=10)
    efc.update(torch.randn(30, 2), torch.arange(30))
    efc.recluster_if_due(5)
    assert torch.equal(all_labels(efc), torch.full((30,), -1))


def test_labels_are_minus_one_for_samples_not_seen_at_the_last_clustering() -> None:
    features, _, _ = make_blobs((40, 40, 40), dim=3)
    efc = EvolvingFeatureClustering(120, 3, num_clusters=3, warmup_epochs=0, recluster_every=2)
    efc.update(features[:80], torch.arange(80))
    assert efc.recluster_if_due(0)
    efc.update(features[80:], torch.arange(80, 120))
    labels = all_labels(efc)
    assert (labels[:80] >= 0).all()
    assert torch.equal(labels[80:], torch.full((40,), -1))


def test_samples_seen_since_the_last_clustering_get_labels_at_the_next() -> None:
    features, _, _ = make_blobs((40, 40, 40), dim=3)
    efc = EvolvingFeatureClustering(120, 3, num_clusters=3, warmup_epochs=0, recluster_every=2)
    efc.update(features[:80], torch.arange(80))
    assert efc.recluster_if_due(0)
    efc.update(features[80:], torch.arange(80, 120))
    assert efc.recluster_if_due(2)
    assert (all_labels(efc) >= 0).all()


def test_labels_are_int64_in_the_order_of_the_requested_indices() -> None:
    features, _, _ = make_blobs((30, 30, 30), dim=2)
    efc = clustered(features, backend="torch", num_clusters=3)
    indices = torch.tensor([5, 88, 0, 5, 41])
    labels = efc.labels(indices)
    assert labels.dtype == torch.int64
    assert labels.shape == (5,)
    assert torch.equal(labels, all_labels(efc)[indices])


@pytest.mark.parametrize("backend", BACKENDS)
def test_labels_are_the_nearest_valid_centroid(backend: str) -> None:
    # One unstructured cloud and few iterations: Lloyd has not converged, so the labels of the
    # last assignment step and the nearest final centroid can disagree unless the labels are
    # recomputed from the final centroids (the paper's assignment equation).
    features = torch.randn(400, 3, generator=torch.Generator().manual_seed(1))
    efc = clustered(features, backend=backend, num_clusters=5, niter=2)
    distances = torch.cdist(features.double(), efc.centroids.double())
    distances[:, ~efc.centroid_valid] = float("inf")
    assert torch.equal(all_labels(efc), distances.argmin(dim=1))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sizes", [EQUAL_SIZES, LONG_TAILED_SIZES], ids=["equal", "long_tailed"])
def test_well_separated_blobs_are_recovered(backend: str, sizes: tuple[int, ...]) -> None:
    features, truth, _ = make_blobs(sizes, dim=8, seed=11)
    efc = clustered(features, backend=backend, num_clusters=len(sizes))
    assert ari(all_labels(efc), truth) >= 0.99


@pytest.mark.parametrize("sizes", [EQUAL_SIZES, LONG_TAILED_SIZES], ids=["equal", "long_tailed"])
def test_faiss_and_torch_backends_give_the_same_partition(sizes: tuple[int, ...]) -> None:
    features, _, _ = make_blobs(sizes, dim=8, seed=12)
    by_faiss = all_labels(clustered(features, backend="faiss", num_clusters=len(sizes)))
    by_torch = all_labels(clustered(features, backend="torch", num_clusters=len(sizes)))
    assert ari(by_faiss, by_torch) == 1.0


@pytest.mark.parametrize("dim", [2, 16])
def test_long_tailed_blobs_are_recovered_in_low_and_high_dimension(dim: int) -> None:
    features, truth, _ = make_blobs(LONG_TAILED_SIZES, dim=dim, seed=13)
    efc = clustered(features, backend="faiss", num_clusters=len(LONG_TAILED_SIZES))
    assert ari(all_labels(efc), truth) >= 0.99


@pytest.mark.parametrize("backend", BACKENDS)
@given(layout_seed=st.integers(0, 2**16), dim=st.integers(2, 16), kmeans_seed=st.integers(0, 2**16))
def test_long_tailed_blobs_are_recovered_for_any_layout_and_kmeans_seed(
    backend: str, layout_seed: int, dim: int, kmeans_seed: int
) -> None:
    # One k-means run misses such layouts about 1% of the time (sklearn's n_init=1 too);
    # three runs keeping the lowest inertia is the configuration that promises recovery.
    features, truth, _ = make_blobs(LONG_TAILED_SIZES, dim=dim, seed=layout_seed)
    efc = clustered(features, backend=backend, num_clusters=5, seed=kmeans_seed, n_init=3)
    assert ari(all_labels(efc), truth) >= 0.99


@pytest.mark.parametrize("backend", BACKENDS)
def test_more_initialisations_keep_the_run_with_the_lowest_inertia(backend: str) -> None:
    # layout and seed found by hypothesis where the single faiss run splits the big blob
    features, truth, _ = make_blobs(LONG_TAILED_SIZES, dim=2, seed=2339)

    def inertia(efc: EvolvingFeatureClustering) -> float:
        centroids = efc.centroids[all_labels(efc)]
        return float(((features - centroids) ** 2).sum())

    single = clustered(features, backend=backend, num_clusters=5, seed=46055)
    several = clustered(features, backend=backend, num_clusters=5, seed=46055, n_init=3)
    assert inertia(several) <= inertia(single) * (1 + 1e-6)
    assert ari(all_labels(several), truth) >= 0.99


def test_auto_backend_clusters_a_cpu_bank() -> None:
    features, truth, _ = make_blobs(LONG_TAILED_SIZES, dim=4, seed=14)
    efc = clustered(features, backend="auto", num_clusters=len(LONG_TAILED_SIZES))
    assert ari(all_labels(efc), truth) >= 0.99


@pytest.mark.parametrize("backend", BACKENDS)
def test_centroids_are_the_means_of_all_their_members(backend: str) -> None:
    # 3000 points for 2 centroids: more than faiss' default sample of 256 points per centroid, so
    # centroids trained on a subsample would miss the member means by about 1/16.
    features, _, _ = make_blobs((1500, 1500), dim=4, seed=15)
    efc = clustered(features, backend=backend, num_clusters=2)
    labels = all_labels(efc)
    assert efc.centroid_valid.all()
    for cluster in range(2):
        mean = features[labels == cluster].double().mean(dim=0)
        torch.testing.assert_close(efc.centroids[cluster].double(), mean, atol=1e-3, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_float16_bank_still_recovers_blobs(backend: str) -> None:
    features, truth, _ = make_blobs(LONG_TAILED_SIZES, dim=8, seed=16)
    efc = clustered(
        features, backend=backend, num_clusters=len(LONG_TAILED_SIZES), bank_dtype=torch.float16
    )
    assert efc.bank.dtype == torch.float16
    assert ari(all_labels(efc), truth) >= 0.99


# ---------------------------------------------------------------------------- stable ids


@pytest.mark.parametrize("backend", BACKENDS)
@given(layout=blob_layouts())
def test_rewriting_the_bank_in_a_permuted_order_keeps_every_label(
    backend: str, layout: tuple[list[int], int, int]
) -> None:
    sizes, dim, seed = layout
    features, _, _ = make_blobs(sizes, dim=dim, seed=seed)
    efc = clustered(features, backend=backend, num_clusters=len(sizes), seed=seed)
    before = all_labels(efc)
    order = torch.randperm(len(features), generator=torch.Generator().manual_seed(seed))
    for chunk in order.split(7):
        efc.update(features[chunk], chunk)
    assert efc.recluster_if_due(1)
    assert torch.equal(all_labels(efc), before)


def assert_blobs_recovered(labels: Tensor, truth: Tensor) -> None:
    """Precondition of the id tests: k-means found the blobs, so no cluster changed."""
    assert ari(labels, truth) == 1.0, "k-means did not recover the blobs"


@pytest.mark.parametrize("backend", BACKENDS)
def test_label_ids_follow_the_centroids_not_the_row_order(backend: str) -> None:
    # Row perm[i] now holds the old feature of row i: the clusters sit where they were, so the
    # sample now at perm[i] must carry the id that the cluster of feature i had.
    features, truth, _ = make_blobs(EQUAL_SIZES, dim=4, seed=21)
    efc = clustered(features, backend=backend, num_clusters=5)
    before = all_labels(efc)
    assert_blobs_recovered(before, truth)
    perm = torch.randperm(len(features), generator=torch.Generator().manual_seed(0))
    efc.update(features, perm)
    assert efc.recluster_if_due(1)
    after = all_labels(efc)
    assert_blobs_recovered(after[perm], truth)
    assert torch.equal(after[perm], before)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sizes", [EQUAL_SIZES, LONG_TAILED_SIZES], ids=["equal", "long_tailed"])
@pytest.mark.parametrize("other_seed", [1, 2, 3, 4])
def test_label_ids_do_not_depend_on_the_kmeans_seed(
    backend: str, sizes: tuple[int, ...], other_seed: int
) -> None:
    features, truth, _ = make_blobs(sizes, dim=4, seed=22)
    first = clustered(features, backend=backend, num_clusters=5, seed=0)
    assert_blobs_recovered(all_labels(first), truth)
    second = EvolvingFeatureClustering(
        len(features),
        4,
        num_clusters=5,
        warmup_epochs=0,
        recluster_every=1,
        backend=backend,
        seed=other_seed,
    )
    second.load_state_dict(first.state_dict())
    assert second.recluster_if_due(1)
    assert_blobs_recovered(all_labels(second), truth)
    assert torch.equal(all_labels(second), all_labels(first))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sizes", [EQUAL_SIZES, LONG_TAILED_SIZES], ids=["equal", "long_tailed"])
def test_small_drift_of_every_blob_keeps_every_label(backend: str, sizes: tuple[int, ...]) -> None:
    features, truth, _ = make_blobs(sizes, dim=4, seed=23)
    efc = clustered(features, backend=backend, num_clusters=5)
    before = all_labels(efc)
    assert_blobs_recovered(before, truth)
    shifts = torch.randn(5, 4, generator=torch.Generator().manual_seed(1))
    efc.update(features + shifts[truth], torch.arange(len(features)))
    assert efc.recluster_if_due(1)
    assert_blobs_recovered(all_labels(efc), truth)
    assert torch.equal(all_labels(efc), before)


@pytest.mark.parametrize("backend", BACKENDS)
def test_small_drift_records_stability_one(backend: str) -> None:
    features, truth, _ = make_blobs(LONG_TAILED_SIZES, dim=4, seed=24)
    efc = clustered(features, backend=backend, num_clusters=5)
    shifts = torch.randn(5, 4, generator=torch.Generator().manual_seed(2))
    efc.update(features + shifts[truth], torch.arange(len(features)))
    assert efc.recluster_if_due(1)
    assert efc.stability == [pytest.approx(1.0)]


# ---------------------------------------------------------------------------- stability, sizes


def test_stability_has_one_value_per_reclustering_within_ari_range() -> None:
    efc = loose_module()
    run_loose_epochs(efc, range(31))
    assert efc.num_clusterings == 6
    assert len(efc.stability) == efc.num_clusterings - 1
    assert all(-1.0 <= value <= 1.0 for value in efc.stability)


def test_stability_is_the_ari_of_consecutive_clusterings_over_samples_labelled_in_both() -> None:
    efc = loose_module()
    history = run_loose_epochs(efc, range(31))
    expected = []
    for previous, current in pairwise(history):
        both = (previous >= 0) & (current >= 0)
        expected.append(ari(previous[both], current[both]))
    assert efc.stability == pytest.approx(expected, abs=1e-12)


def test_stability_history_buffer_holds_the_stability_values() -> None:
    efc = loose_module()
    run_loose_epochs(efc, range(31))
    assert efc.stability_history.tolist() == pytest.approx(efc.stability, abs=0)


def test_cluster_sizes_count_the_samples_carrying_each_label() -> None:
    efc = loose_module()
    run_loose_epochs(efc, range(12))
    efc.update(*loose_epoch_batch(99))  # newly seen samples stay unlabelled until next time
    labels = all_labels(efc)
    labelled = labels[labels >= 0]
    sizes = efc.cluster_sizes
    assert sizes.dtype == torch.int64
    assert torch.equal(sizes, torch.bincount(labelled, minlength=4))
    assert int(sizes.sum()) == len(labelled)


def plotted_points(artist: object) -> tuple[list[float], list[float]]:
    """The (x, y) data of a Line2D or of a scatter collection; empty for other artists."""
    if hasattr(artist, "get_xydata"):
        data = artist.get_xydata()
    elif hasattr(artist, "get_offsets"):
        data = artist.get_offsets()
    else:
        return [], []
    return [float(x) for x, _ in data], [float(y) for _, y in data]


def test_plot_stability_shows_one_point_per_reclustering_at_its_epoch() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.axes import Axes

    efc = loose_module()
    run_loose_epochs(efc, range(31))
    ax = plot_stability(efc.cluster_epochs[1:].tolist(), efc.stability)
    try:
        assert isinstance(ax, Axes)
        epochs = [float(epoch) for epoch in efc.cluster_epochs.tolist()[1:]]
        drawn = [plotted_points(artist) for artist in [*ax.lines, *ax.collections]]
        assert any(xs == epochs and ys == pytest.approx(efc.stability) for xs, ys in drawn), drawn
    finally:
        plt.close(ax.figure)


def test_plot_stability_draws_on_the_given_axes() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    efc = loose_module()
    run_loose_epochs(efc, range(31))
    figure, ax = plt.subplots()
    try:
        epochs = efc.cluster_epochs[1:].tolist()
        assert plot_stability(epochs, efc.stability, ax=ax, label="run") is ax
        assert len(ax.lines) == 1 and ax.lines[0].get_label() == "run"
    finally:
        plt.close(figure)


def test_plot_stability_refuses_epochs_and_aris_of_different_lengths() -> None:
    with pytest.raises(ValueError, match="epochs and aris must be as long, got 2 and 1"):
        plot_stability([5, 10], [0.5])


# ---------------------------------------------------------------------------- degenerate banks


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("num_seen", [1, 3])
def test_more_clusters_than_seen_samples(backend: str, num_seen: int) -> None:
    efc = EvolvingFeatureClustering(
        20, 3, num_clusters=5, warmup_epochs=0, recluster_every=1, backend=backend
    )
    efc.update(torch.randn(num_seen, 3), torch.arange(num_seen))
    assert efc.recluster_if_due(0)
    labels = all_labels(efc)
    assert ((labels[:num_seen] >= 0) & (labels[:num_seen] < 5)).all()
    assert torch.equal(labels[num_seen:], torch.full((20 - num_seen,), -1))
    assert len(labels[:num_seen].unique()) <= num_seen
    assert int(efc.cluster_sizes.sum()) == num_seen


@pytest.mark.parametrize("backend", BACKENDS)
def test_many_duplicate_rows_cluster_without_error_or_nan(backend: str) -> None:
    features = torch.cat(
        [torch.full((100, 3), 2.5), torch.tensor([[0.0, 0.0, 0.0], [9.0, 1, 1], [-4, 7, 3]])]
    )
    efc = clustered(features, backend=backend, num_clusters=5)
    labels = all_labels(efc)
    assert ((labels >= 0) & (labels < 5)).all()
    assert efc.centroid_valid.any()
    assert torch.isfinite(efc.centroids[efc.centroid_valid]).all()
    assert len(labels[:100].unique()) == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_identical_rows_only_cluster_without_error_or_nan(backend: str) -> None:
    efc = clustered(torch.ones(50, 2), backend=backend, num_clusters=3)
    labels = all_labels(efc)
    assert ((labels >= 0) & (labels < 3)).all()
    assert torch.isfinite(efc.centroids[efc.centroid_valid]).all()
    assert int(efc.cluster_sizes.sum()) == 50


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
