"""The k-means of EFC against literal re-implementations (loops over points, float64): the
greedy k-means++ seeding, Lloyd's iterations, chunked reads of a float16 bank, and the ARI."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st
from sklearn.metrics import adjusted_rand_score

from longtail_contrast import EvolvingFeatureClustering, kmeans
from longtail_contrast.kmeans import Points, kmeans_plus_plus, kmeans_torch
from longtail_contrast.metrics import adjusted_rand_index


def squared(a: list[float], b: list[float]) -> float:
    return sum((x - y) ** 2 for x, y in zip(a, b, strict=True))


def literal_seed(
    points: list[list[float]], chosen: list[list[float]], generator: torch.Generator
) -> None:
    """Replay greedy k-means++ with ``generator``'s draws exactly as documented and check that
    each of the ``chosen`` centroids is a best candidate of its step. Two candidates can lower
    the total equally (each only captures the other): then either is right, and the replay
    goes on with the one chosen."""
    n, k, candidates = len(points), len(chosen), 2 + int(math.log(len(chosen)))
    first = int(torch.randint(n, (1,), generator=generator))
    assert chosen[0] == points[first]
    closest = [squared(p, points[first]) for p in points]
    for step in range(1, k):
        total = sum(closest)
        if total <= 0:
            picks = torch.randint(n, (candidates,), generator=generator).tolist()
        else:
            uniform = torch.rand(candidates, generator=generator, dtype=torch.float64).tolist()
            picks = []
            for u in uniform:  # the first point whose running potential reaches u * total
                running, pick = 0.0, n - 1
                for i, potential in enumerate(closest):
                    running += potential
                    if running >= u * total:
                        pick = i
                        break
                picks.append(pick)
        sums = [sum(min(c, squared(p, points[pick])) for c, p in zip(closest, points, strict=True))
                for pick in picks]  # fmt: skip
        best = [pick for pick, value in zip(picks, sums, strict=True)
                if value <= min(sums) + 1e-6 * max(total, 1.0)]  # fmt: skip
        assert chosen[step] in [points[pick] for pick in best], f"step {step}"
        centre = chosen[step]
        closest = [min(c, squared(p, centre)) for c, p in zip(closest, points, strict=True)]


def literal_lloyd(points: list[list[float]], centres: list[list[float]], niter: int) -> tuple:
    """Lloyd's algorithm, one point at a time; an empty cluster takes the farthest point."""
    centres = [list(c) for c in centres]
    for _ in range(niter):
        labels, distances = [], []
        for p in points:
            d = [squared(p, c) for c in centres]
            labels.append(d.index(min(d)))
            distances.append(min(d))
        members = [[p for p, label in zip(points, labels, strict=True) if label == j]
                   for j in range(len(centres))]  # fmt: skip
        far = sorted(range(len(points)), key=lambda i: -distances[i])
        empties = 0
        for j, group in enumerate(members):
            if group:
                centres[j] = [sum(column) / len(group) for column in zip(*group, strict=True)]
            else:
                centres[j] = list(points[far[empties]])
                empties += 1
    labels = []
    for p in points:
        d = [squared(p, c) for c in centres]
        labels.append(d.index(min(d)))
    return centres, labels


def blobs(seed: int, n: int, dim: int, k: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    centres = 6 * torch.randn(k, dim, generator=generator)
    labels = torch.randint(k, (n,), generator=generator)
    return centres[labels] + torch.randn(n, dim, generator=generator)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000), n=st.integers(2, 40), dim=st.integers(1, 5), k=st.integers(1, 6)
)
@example(seed=148, n=4, dim=4, k=2)  # a tie: the two candidates lower the total equally
def test_seeding_draws_the_literal_greedy_kmeans_plus_plus_rows(
    seed: int, n: int, dim: int, k: int
) -> None:
    features = blobs(seed, n, dim, 3)
    k = min(k, n)
    got = kmeans_plus_plus(features, k, torch.Generator().manual_seed(seed))
    assert got.shape == (k, dim) and got.dtype == torch.float32
    literal_seed(features.tolist(), got.tolist(), torch.Generator().manual_seed(seed))


def test_seeding_of_duplicate_points_draws_uniformly() -> None:
    features = torch.ones(5, 2)
    got = kmeans_plus_plus(features, 3, torch.Generator().manual_seed(0))
    assert torch.equal(got, torch.ones(3, 2))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000), n=st.integers(3, 40), dim=st.integers(1, 4), k=st.integers(1, 5)
)
def test_lloyd_equals_the_literal_loop(seed: int, n: int, dim: int, k: int) -> None:
    features = blobs(seed, n, dim, 3)
    k = min(k, n)
    initial = features[torch.randperm(n, generator=torch.Generator().manual_seed(seed))[:k]]
    centroids, labels = kmeans_torch(features, initial, niter=5)
    expected, expected_labels = literal_lloyd(features.double().tolist(), initial.tolist(), 5)
    assert labels.tolist() == expected_labels
    torch.testing.assert_close(centroids, torch.tensor(expected, dtype=torch.float32))


def test_an_empty_cluster_takes_the_farthest_point() -> None:
    features = torch.tensor([[0.0], [0.1], [0.2], [10.0]])
    initial = torch.tensor([[0.1], [100.0]])  # the second centroid attracts no point
    centroids, labels = kmeans_torch(features, initial, niter=1)
    assert centroids[1].tolist() == [10.0] and labels.tolist() == [0, 0, 0, 1]


def test_chunked_reads_of_a_masked_float16_bank_equal_one_float32_pass(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    bank = blobs(1, 50, 3, 3).half()
    rows = torch.rand(50, generator=torch.Generator().manual_seed(2)) > 0.3
    expected = bank[rows].float()
    monkeypatch.setattr(kmeans, "_CHUNK_ROWS", 7)  # several chunks, the last one partial
    points = Points(bank, rows)
    chunks = [(where, chunk.clone()) for where, chunk in points.chunks()]
    assert len(chunks) == math.ceil(int(rows.sum()) / 7)
    assert torch.equal(torch.cat([chunk for _, chunk in chunks]), expected)
    assert torch.equal(points.gather(), expected)
    torch.testing.assert_close(points.norms, (expected * expected).sum(1))
    assert torch.equal(points.at(torch.tensor([0, 5, 20])), expected[[0, 5, 20]])
    initial = expected[:3]
    centroids, labels = kmeans.lloyd(points, initial, 10)
    monkeypatch.setattr(kmeans, "_CHUNK_ROWS", 8192)
    whole_centroids, whole_labels = kmeans_torch(expected, initial, 10)
    assert torch.equal(labels, whole_labels)
    torch.testing.assert_close(centroids, whole_centroids, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("scale", [1.0, 2.0**100, 2.0**-100])
def test_kmeans_scales_a_copy_and_leaves_the_features_as_they_were(scale: float) -> None:
    """Outside 2^+-32 the points are scaled by a power of two, as read: never in place, so
    neither the caller's features nor a float32 bank (which faiss's copy would alias) move."""
    generator = torch.Generator().manual_seed(0)
    features = torch.randn(40, 3, generator=generator) * scale
    before = features.clone()
    initial = features[:3].clone()
    for centroids, labels in (
        kmeans.kmeans_faiss(features, initial, 5),
        kmeans_torch(features, initial, 5),
    ):
        assert torch.equal(features, before)
        assert labels.shape == (40,) and bool(torch.isfinite(centroids).all())
    kmeans_plus_plus(features, 3, torch.Generator().manual_seed(0))
    assert torch.equal(features, before)
    points = Points(features)
    points.gather()
    assert torch.equal(features, before)


def test_a_float16_bank_clusters_as_its_float32_copy() -> None:
    features = blobs(3, 200, 8, 4).half().float()  # exactly representable in float16
    labels = {}
    for dtype in (torch.float16, torch.float32):
        efc = EvolvingFeatureClustering(200, 8, num_clusters=4, warmup_epochs=0, backend="torch",
                                        bank_dtype=dtype)  # fmt: skip
        efc.update(features.to(dtype), torch.arange(200))
        efc.recluster(0)
        labels[dtype] = efc.labels(torch.arange(200))
    assert torch.equal(labels[torch.float16], labels[torch.float32])


@settings(max_examples=60, deadline=None)
@given(
    first=st.lists(st.integers(0, 4), min_size=1, max_size=60),
    data=st.data(),
)
def test_adjusted_rand_index_equals_scikit_learn(first: list[int], data: st.DataObject) -> None:
    second = data.draw(st.lists(st.integers(-1, 6), min_size=len(first), max_size=len(first)))
    got = adjusted_rand_index(torch.tensor(first, dtype=torch.int32), torch.tensor(second))
    assert got == pytest.approx(adjusted_rand_score(first, second), abs=1e-12)


def test_adjusted_rand_index_edge_cases() -> None:
    empty = torch.zeros(0, dtype=torch.long)
    assert adjusted_rand_index(empty, empty) == 1.0
    same = torch.zeros(5, dtype=torch.long)
    assert adjusted_rand_index(same, same) == 1.0
    distinct = torch.arange(5)
    assert adjusted_rand_index(distinct, distinct) == 1.0
    assert adjusted_rand_index(same, distinct) == adjusted_rand_score([0] * 5, list(range(5)))


def test_a_points_distances_do_not_depend_on_the_threads_or_its_chunk(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Sharded ranks run one thread each and read their block in chunks that start elsewhere
    than one process's: every point's squared distances, and so its label, must come out bit
    for bit the same, or points near a boundary change clusters between the two."""
    generator = torch.Generator().manual_seed(5)
    features = torch.randn(3000, 128, generator=generator)
    centroids = torch.randn(5, 128, generator=generator)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        _, whole, _, _ = kmeans.assign(Points(features), centroids, accumulate=False)
        torch.set_num_threads(1)
        monkeypatch.setattr(kmeans, "_CHUNK_ROWS", 700)  # chunks start at other points
        _, block, _, _ = kmeans.assign(Points(features[1234:]), centroids, accumulate=False)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(block, whole[1234:])
