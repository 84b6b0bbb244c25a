"""Paired bootstrap intervals of a variant's change against variant 0."""

from __future__ import annotations

import pytest
import torch

from examples.sail.studies.intervals import paired_change, paired_changes


def errors(seeds: int, windows: int, seed: int = 0) -> dict[int, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return {s: 0.5 + torch.rand(windows, generator=generator) for s in range(seeds)}


def test_a_constant_ratio_gives_that_change_with_no_spread() -> None:
    plain = errors(3, 50)
    ours = {s: 0.9 * e for s, e in plain.items()}
    change = paired_change(ours, plain, torch.ones(50, dtype=torch.bool), resamples=200)
    assert change == pytest.approx((-10.0, -10.0, -10.0))


def test_the_change_is_the_mean_over_seeds_of_each_seeds_change_on_the_subset() -> None:
    plain, ours = errors(2, 40, seed=1), errors(2, 40, seed=2)
    subset = torch.arange(40) % 3 == 0
    expected = (
        sum(
            100 * (float(ours[s][subset].mean()) / float(plain[s][subset].mean()) - 1)
            for s in (0, 1)
        )
        / 2
    )
    change = paired_change(ours, plain, subset, resamples=100)
    assert change.percent == pytest.approx(expected)
    assert change.low < change.percent < change.high


def test_the_interval_is_the_quantile_of_the_literal_two_level_resampling() -> None:
    plain, ours = errors(3, 12, seed=3), errors(3, 12, seed=4)
    subset = torch.arange(12) < 9
    resamples = 50  # one batch of draws
    generator = torch.Generator().manual_seed(7)
    seeds = torch.randint(3, (resamples, 3), generator=generator)
    windows = torch.randint(9, (resamples, 3, 9), generator=generator)
    statistics = []
    for b in range(resamples):
        per_seed = []
        for j in range(3):
            s = int(seeds[b, j])
            picked = [int(i) for i in windows[b, j]]
            a = sum(float(ours[s][:9][i]) for i in picked) / 9
            c = sum(float(plain[s][:9][i]) for i in picked) / 9
            per_seed.append(100 * (a - c) / c)
        statistics.append(sum(per_seed) / 3)
    low, high = torch.quantile(torch.tensor(statistics, dtype=torch.float64),
                               torch.tensor([0.025, 0.975], dtype=torch.float64))  # fmt: skip
    change = paired_change(ours, plain, subset, resamples=resamples, seed=7)
    assert (change.low, change.high) == pytest.approx((float(low), float(high)))


def test_more_windows_and_seeds_give_a_narrower_interval() -> None:
    def width(seeds: int, windows: int) -> float:
        plain, noise = errors(seeds, windows, seed=5), errors(seeds, windows, seed=6)
        ours = {s: plain[s] * (0.8 + 0.4 * (noise[s] - 0.5)) for s in plain}
        change = paired_change(ours, plain, torch.ones(windows, dtype=torch.bool))
        return change.high - change.low

    assert width(5, 400) < width(2, 20)


def test_the_same_seed_gives_the_same_interval_and_only_shared_seeds_count() -> None:
    plain, ours = errors(3, 30, seed=8), errors(4, 30, seed=9)
    subset = torch.ones(30, dtype=torch.bool)
    first = paired_change(ours, plain, subset, resamples=300, seed=1)
    assert paired_change(ours, plain, subset, resamples=300, seed=1) == first
    assert paired_change({s: ours[s] for s in range(3)}, plain, subset, resamples=300, seed=1) == (
        first
    )


def test_several_variants_at_once_equal_one_call_each() -> None:
    """Variants of the same seeds share the draws (and one of other seeds draws its own): each
    result is bit for bit that of its own call, over several batches of draws."""
    plain = errors(4, 70, seed=10)
    variants = {"a": errors(4, 70, seed=11), "b": errors(4, 70, seed=12)}
    variants["c"] = {s: e for s, e in errors(4, 70, seed=13).items() if s != 2}
    subset = torch.arange(70) % 4 != 1
    together = paired_changes(variants, plain, subset, resamples=150, seed=3)
    assert list(together) == ["a", "b", "c"]
    for name, ours in variants.items():
        assert together[name] == paired_change(ours, plain, subset, resamples=150, seed=3), name
    assert together["a"] != together["b"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"ours": {5: torch.ones(4)}}, "share at least one seed"),
        ({"subset": torch.zeros(4, dtype=torch.bool)}, "at least one window"),
        ({"subset": torch.ones(4)}, "bool tensor"),
        ({"subset": torch.ones(3, dtype=torch.bool)}, r"must be \(W,\) = \(3,\)"),
        ({"resamples": 0}, "resamples must be an integer >= 1"),
        ({"confidence": 1.0}, r"confidence must lie in \(0, 1\)"),
        ({"plain": {0: torch.zeros(4)}}, "must be > 0"),
        ({"ours": {0: torch.tensor([1.0, float("nan"), 1.0, 1.0])}}, "finite"),
    ],
)
def test_bad_input_is_refused(kwargs: dict, message: str) -> None:
    arguments = {
        "ours": {0: torch.ones(4)},
        "plain": {0: torch.ones(4)},
        "subset": torch.ones(4, dtype=torch.bool),
    } | kwargs
    subset = arguments.pop("subset")
    with pytest.raises(ValueError, match=message):
        paired_change(arguments.pop("ours"), arguments.pop("plain"), subset, **arguments)
