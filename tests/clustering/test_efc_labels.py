"""EvolvingFeatureClustering: the labels k-means gives, on blobs and on degenerate banks."""

from __future__ import annotations

import pytest
import torch
from _blobs import LONG_TAILED_SIZES, ari, make_blobs
from _efc_banks import BACKENDS, EQUAL_SIZES, all_labels, clustered
from hypothesis import given
from hypothesis import strategies as st

from longtail_contrast import EvolvingFeatureClustering

# ---------------------------------------------------------------------------- labels


def test_labels_are_minus_one_before_the_first_clustering() -> None:
    efc = EvolvingFeatureClustering(30, 2, num_clusters=3, warmup_epochs=10)
    efc.update(torch.randn(30, 2), torch.arange(30))
    efc.recluster_if_due(5)
    assert torch.equal(all_labels(efc), torch.full((30,), -1))


def clustered_on_80_then_40_more() -> EvolvingFeatureClustering:
    """A bank of 120 blob points: the first 80 seen and clustered at epoch 0 (due every 2
    epochs), the other 40 seen after it."""
    features, _, _ = make_blobs((40, 40, 40), dim=3)
    efc = EvolvingFeatureClustering(120, 3, num_clusters=3, warmup_epochs=0, recluster_every=2)
    efc.update(features[:80], torch.arange(80))
    assert efc.recluster_if_due(0)
    efc.update(features[80:], torch.arange(80, 120))
    return efc


def test_labels_are_minus_one_for_samples_not_seen_at_the_last_clustering() -> None:
    efc = clustered_on_80_then_40_more()
    labels = all_labels(efc)
    assert (labels[:80] >= 0).all()
    assert torch.equal(labels[80:], torch.full((40,), -1))


def test_samples_seen_since_the_last_clustering_get_labels_at_the_next() -> None:
    efc = clustered_on_80_then_40_more()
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
