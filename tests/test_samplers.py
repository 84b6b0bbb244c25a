"""PseudoLabelBalancedSampler: draws with weight 1 / (size of the sample's pseudo-label group)."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch
from _blobs import LONG_TAILED_SIZES, make_blobs
from hypothesis import given
from hypothesis import strategies as st
from torch import Tensor

from longtail_contrast import EvolvingFeatureClustering, PseudoLabelBalancedSampler

MANY = 120_000  # draws for frequency checks: a share's standard error is below 0.0015
TOLERANCE = 0.01


def fixed(labels: Tensor) -> Callable[[], Tensor]:
    return lambda: labels


def grouped_labels(*sizes: int, unlabelled: int = 0) -> Tensor:
    """Cluster j holds sizes[j] consecutive samples; ``unlabelled`` samples labelled -1 follow."""
    clusters = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    return torch.cat([clusters, torch.full((unlabelled,), -1)])


def draws(sampler: PseudoLabelBalancedSampler) -> Tensor:
    return torch.tensor(list(sampler), dtype=torch.int64)


def group_shares(drawn: Tensor, labels: Tensor) -> dict[int, float]:
    """Fraction of the draws that fall in each label group (-1 is a group of its own)."""
    drawn_labels = labels[drawn]
    return {int(group): float((drawn_labels == group).double().mean()) for group in labels.unique()}


def sample_frequencies(drawn: Tensor, num_samples: int) -> Tensor:
    return torch.bincount(drawn, minlength=num_samples).double() / len(drawn)


def assert_all_close_to(values: list[float] | Tensor, target: float) -> None:
    for value in values:
        assert abs(float(value) - target) < TOLERANCE, (list(values), target)


# ---------------------------------------------------------------------------- basics


def test_yields_python_ints_in_range() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(5, 3)), 8, num_draws=200)
    drawn = list(sampler)
    assert all(isinstance(index, int) for index in drawn)
    assert all(0 <= index < 8 for index in drawn)


def test_draws_num_samples_indices_by_default() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(5, 3)), 8)
    assert len(sampler) == 8
    assert len(list(sampler)) == 8


def test_num_draws_sets_the_length() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(5, 3)), 8, num_draws=37)
    assert len(sampler) == 37
    assert len(list(sampler)) == 37


def test_draws_with_replacement() -> None:
    # 50 uniform draws out of 50 without a repeat has probability 50!/50**50 < 1e-20.
    sampler = PseudoLabelBalancedSampler(fixed(torch.full((50,), -1)), 50)
    assert len(set(sampler)) < 50


def test_is_a_torch_sampler_usable_by_a_dataloader() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(5, 3)), 8, num_draws=12)
    assert isinstance(sampler, torch.utils.data.Sampler)
    loader = torch.utils.data.DataLoader(torch.arange(8) * 10, batch_size=4, sampler=sampler)
    batches = list(loader)
    assert torch.equal(torch.cat(batches), draws(sampler) * 10)


# ---------------------------------------------------------------------------- weights


def test_all_unlabelled_draws_every_sample_equally_often() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(torch.full((10,), -1)), 10, num_draws=MANY)
    assert_all_close_to(sample_frequencies(draws(sampler), 10), 0.1)


def test_each_cluster_is_drawn_equally_often_despite_long_tailed_sizes() -> None:
    labels = grouped_labels(500, 50, 5)
    sampler = PseudoLabelBalancedSampler(fixed(labels), len(labels), num_draws=MANY)
    shares = group_shares(draws(sampler), labels)
    assert set(shares) == {0, 1, 2}
    assert_all_close_to(list(shares.values()), 1 / 3)


def test_unlabelled_samples_form_one_more_group() -> None:
    labels = grouped_labels(500, 50, 5, unlabelled=20)
    sampler = PseudoLabelBalancedSampler(fixed(labels), len(labels), num_draws=MANY)
    shares = group_shares(draws(sampler), labels)
    assert set(shares) == {-1, 0, 1, 2}
    assert_all_close_to(list(shares.values()), 1 / 4)


def test_members_of_a_cluster_are_drawn_equally_often() -> None:
    labels = grouped_labels(500, 50, 5)
    sampler = PseudoLabelBalancedSampler(fixed(labels), len(labels), num_draws=MANY)
    frequencies = sample_frequencies(draws(sampler), len(labels))
    assert_all_close_to(frequencies[550:], 1 / 15)  # the 5 members of the smallest cluster
    assert_all_close_to([frequencies[500:550].sum()], 1 / 3)


def test_unused_label_ids_take_no_share() -> None:
    labels = torch.cat([torch.full((90,), 4), torch.zeros(10, dtype=torch.int64)])
    sampler = PseudoLabelBalancedSampler(fixed(labels), 100, num_draws=MANY)
    shares = group_shares(draws(sampler), labels)
    assert_all_close_to([shares[0], shares[4]], 1 / 2)


@given(labels=st.lists(st.integers(-1, 4), min_size=1, max_size=40))
def test_every_label_group_gets_an_equal_share_for_any_labelling(labels: list[int]) -> None:
    label_tensor = torch.tensor(labels, dtype=torch.int64)
    sampler = PseudoLabelBalancedSampler(fixed(label_tensor), len(labels), num_draws=60_000)
    shares = group_shares(draws(sampler), label_tensor)
    num_groups = len(label_tensor.unique())
    # share standard error <= 0.0021 at 60 000 draws; 0.02 is about ten of them
    assert all(abs(share - 1 / num_groups) < 0.02 for share in shares.values()), shares


def test_balances_the_clusters_found_by_evolving_feature_clustering() -> None:
    features, _, _ = make_blobs(LONG_TAILED_SIZES, dim=4, seed=5)
    efc = EvolvingFeatureClustering(len(features), 4, num_clusters=5, warmup_epochs=0)
    efc.update(features, torch.arange(len(features)))
    assert efc.recluster_if_due(0)
    sampler = PseudoLabelBalancedSampler(
        lambda: efc.labels(torch.arange(len(features))), len(features), num_draws=MANY
    )
    shares = group_shares(draws(sampler), efc.labels(torch.arange(len(features))))
    assert set(shares) == {0, 1, 2, 3, 4}
    assert_all_close_to(list(shares.values()), 1 / 5)


# ---------------------------------------------------------------------------- labels_fn


def test_labels_fn_is_called_once_per_iteration() -> None:
    calls = []

    def labels_fn() -> Tensor:
        calls.append(None)
        return grouped_labels(3, 3)

    sampler = PseudoLabelBalancedSampler(labels_fn, 6)
    before = len(calls)
    list(sampler)
    list(sampler)
    list(sampler)
    assert len(calls) - before == 3


def test_new_labels_change_the_weights_of_the_next_iteration() -> None:
    current = {"labels": torch.full((100,), -1)}
    sampler = PseudoLabelBalancedSampler(lambda: current["labels"], 100, num_draws=MANY)
    assert_all_close_to([sample_frequencies(draws(sampler), 100)[0]], 1 / 100)
    current["labels"] = torch.cat([torch.zeros(1, dtype=torch.int64), torch.ones(99).long()])
    sampler.set_epoch(1)
    assert_all_close_to([sample_frequencies(draws(sampler), 100)[0]], 1 / 2)


# ---------------------------------------------------------------------------- determinism


def test_same_seed_and_epoch_give_the_same_sequence() -> None:
    labels = grouped_labels(30, 5, unlabelled=5)
    a = PseudoLabelBalancedSampler(fixed(labels), 40, num_draws=500, seed=7)
    b = PseudoLabelBalancedSampler(fixed(labels), 40, num_draws=500, seed=7)
    a.set_epoch(3)
    b.set_epoch(3)
    assert torch.equal(draws(a), draws(b))


def test_iterating_twice_in_one_epoch_repeats_the_sequence() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(30, 5)), 35, num_draws=500)
    assert torch.equal(draws(sampler), draws(sampler))


def test_different_seeds_give_different_sequences() -> None:
    labels = grouped_labels(30, 5)
    a = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=500, seed=0)
    b = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=500, seed=1)
    assert not torch.equal(draws(a), draws(b))


def test_set_epoch_changes_the_sequence() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(30, 5)), 35, num_draws=500)
    epoch_zero = draws(sampler)
    sampler.set_epoch(1)
    assert not torch.equal(draws(sampler), epoch_zero)


def test_returning_to_an_epoch_returns_to_its_sequence() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(30, 5)), 35, num_draws=500)
    sampler.set_epoch(4)
    epoch_four = draws(sampler)
    sampler.set_epoch(5)
    draws(sampler)
    sampler.set_epoch(4)
    assert torch.equal(draws(sampler), epoch_four)


def test_default_epoch_is_zero() -> None:
    labels = grouped_labels(30, 5)
    default = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=500)
    explicit = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=500)
    explicit.set_epoch(0)
    assert torch.equal(draws(default), draws(explicit))


def test_generator_is_seeded_with_seed_plus_epoch() -> None:
    labels = grouped_labels(30, 5)
    a = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=500, seed=3)
    b = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=500, seed=5)
    a.set_epoch(2)
    assert torch.equal(draws(a), draws(b))


def test_sampling_does_not_touch_the_global_random_state() -> None:
    sampler = PseudoLabelBalancedSampler(fixed(grouped_labels(30, 5)), 35, num_draws=500)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    draws(sampler)
    assert torch.equal(torch.rand(3), expected)


# ---------------------------------------------------------------------------- distributed


def rank_shares(
    labels: Tensor, num_draws: int, world_size: int, *, seed: int = 0, epoch: int = 0
) -> list[Tensor]:
    shares = []
    for rank in range(world_size):
        sampler = PseudoLabelBalancedSampler(
            fixed(labels),
            len(labels),
            num_draws=num_draws,
            seed=seed,
            rank=rank,
            world_size=world_size,
        )
        sampler.set_epoch(epoch)
        shares.append(draws(sampler))
    return shares


def global_draw(labels: Tensor, num_draws: int, *, seed: int = 0, epoch: int = 0) -> Tensor:
    sampler = PseudoLabelBalancedSampler(
        fixed(labels), len(labels), num_draws=num_draws, seed=seed, rank=0, world_size=1
    )
    sampler.set_epoch(epoch)
    return draws(sampler)


@pytest.mark.parametrize(("num_draws", "world_size"), [(101, 2), (100, 2), (100, 3), (7, 4)])
def test_len_of_a_rank_share_is_num_draws_over_world_size_rounded_up(
    num_draws: int, world_size: int
) -> None:
    for rank in range(world_size):
        sampler = PseudoLabelBalancedSampler(
            fixed(grouped_labels(30, 5)), 35, num_draws=num_draws, rank=rank, world_size=world_size
        )
        assert len(sampler) == math.ceil(num_draws / world_size)
        assert len(list(sampler)) == len(sampler)


def test_two_rank_shares_interleave_to_the_single_process_draw() -> None:
    labels = grouped_labels(30, 5, unlabelled=3)
    rank0, rank1 = rank_shares(labels, 101, 2, seed=9, epoch=2)
    single = global_draw(labels, 102, seed=9, epoch=2)
    assert torch.equal(single[0::2], rank0)
    assert torch.equal(single[1::2], rank1)


@given(
    num_draws=st.integers(1, 200),
    world_size=st.integers(1, 4),
    seed=st.integers(0, 1000),
    epoch=st.integers(0, 20),
)
def test_rank_shares_partition_one_global_draw(
    num_draws: int, world_size: int, seed: int, epoch: int
) -> None:
    labels = grouped_labels(20, 6, 1, unlabelled=4)
    shares = rank_shares(labels, num_draws, world_size, seed=seed, epoch=epoch)
    total = math.ceil(num_draws / world_size) * world_size
    single = global_draw(labels, total, seed=seed, epoch=epoch)
    for rank, share in enumerate(shares):
        assert torch.equal(single[rank::world_size], share)


def test_defaults_to_rank_zero_of_one_without_torch_distributed() -> None:
    assert not torch.distributed.is_initialized()
    labels = grouped_labels(30, 5)
    default = PseudoLabelBalancedSampler(fixed(labels), 35, num_draws=99, seed=4)
    explicit = PseudoLabelBalancedSampler(
        fixed(labels), 35, num_draws=99, seed=4, rank=0, world_size=1
    )
    assert len(default) == 99
    assert torch.equal(draws(default), draws(explicit))


# ---------------------------------------------------------------------------- validation


@pytest.mark.parametrize("shape", [(7,), (9,), (8, 1), ()])
def test_labels_of_the_wrong_shape_raise_value_error(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="label"):
        list(PseudoLabelBalancedSampler(fixed(torch.zeros(shape, dtype=torch.int64)), 8))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_labels_of_a_non_integer_dtype_raise_type_error(dtype: torch.dtype) -> None:
    with pytest.raises(TypeError, match="label"):
        list(PseudoLabelBalancedSampler(fixed(torch.zeros(8, dtype=dtype)), 8))


@pytest.mark.parametrize("num_samples", [0, -1])
def test_non_positive_num_samples_raises(num_samples: int) -> None:
    with pytest.raises(ValueError, match="num_samples"):
        PseudoLabelBalancedSampler(fixed(torch.zeros(1, dtype=torch.int64)), num_samples)


@pytest.mark.parametrize("num_draws", [0, -4])
def test_non_positive_num_draws_raises(num_draws: int) -> None:
    with pytest.raises(ValueError, match="num_draws"):
        PseudoLabelBalancedSampler(fixed(grouped_labels(3)), 3, num_draws=num_draws)


@pytest.mark.parametrize(("rank", "world_size"), [(2, 2), (-1, 2), (1, 1), (5, 3)])
def test_rank_outside_world_size_raises(rank: int, world_size: int) -> None:
    with pytest.raises(ValueError, match="rank"):
        PseudoLabelBalancedSampler(fixed(grouped_labels(3)), 3, rank=rank, world_size=world_size)
