"""EvolvingFeatureClustering: stable label ids, stability (ARI), cluster sizes, plots."""

from __future__ import annotations

from itertools import pairwise

import pytest
import torch
from _blobs import LONG_TAILED_SIZES, ari, make_blobs
from _efc_banks import (
    BACKENDS,
    EQUAL_SIZES,
    all_labels,
    clustered,
    loose_epoch_batch,
    loose_module,
    run_loose_epochs,
)
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor

from longtail_contrast import EvolvingFeatureClustering
from longtail_contrast.plots import plot_stability


@st.composite
def blob_layouts(draw: st.DrawFn) -> tuple[list[int], int, int]:
    """(sizes, dim, seed): 2-6 blobs of 5-60 points in 2-8 dimensions."""
    num_blobs = draw(st.integers(2, 6))
    sizes = draw(st.lists(st.integers(5, 60), min_size=num_blobs, max_size=num_blobs))
    dim = draw(st.integers(2, 8))
    seed = draw(st.integers(0, 2**16))
    return sizes, dim, seed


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
