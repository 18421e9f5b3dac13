"""The pooled comparison over trainings: exact sign-flip test and bootstrap interval."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from xspec.report.exact_tests import mcnemar_exact
from xspec.report.pooled_tests import (
    bootstrap_interval,
    pair_differences,
    pooled_difference,
    sign_flip_p,
)


def _brute_force_p(a: np.ndarray) -> float:
    """Every sign vector enumerated: P(|sum s_i a_i| >= |sum a_i|)."""
    observed = abs(a.sum())
    hits = sum(
        abs(np.dot(signs, a)) >= observed for signs in itertools.product((-1, 1), repeat=len(a))
    )
    return hits / 2 ** len(a)


def test_one_training_each_is_the_exact_mcnemar_test() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        method, reference = rng.random((2, 48)) < rng.uniform(0.2, 0.8, (2, 1))
        num, den = pair_differences(method, reference)
        wins = int((method & ~reference).sum())
        losses = int((~method & reference).sum())
        assert den == 1
        assert sign_flip_p(num) == pytest.approx(mcnemar_exact(wins, losses), rel=1e-12)


def test_the_convolution_is_the_enumeration() -> None:
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = rng.integers(-9, 10, size=rng.integers(1, 12))
        assert sign_flip_p(a) == pytest.approx(_brute_force_p(a), abs=1e-12)


def test_no_difference_gives_p_one() -> None:
    assert sign_flip_p(np.zeros(10, np.int64)) == 1.0
    same = np.ones((3, 8), bool)
    d = pooled_difference(same, same)
    assert d.p == 1.0 and d.difference == 0.0 and (d.favour, d.against) == (0, 0)


def test_pooled_difference_averages_each_sides_trainings() -> None:
    """Pair 0: 3 of 3 trainings against a start that fails: +1; pair 1: 1 of 3 against a start
    that succeeds: -2/3; pair 2: 2 of 3 against a failure: +2/3; pair 3: nothing."""
    method = np.array([[1, 0, 1, 0], [1, 1, 1, 0], [1, 0, 0, 0]], bool)
    start = np.array([[0, 1, 0, 0]], bool)
    num, den = pair_differences(method, start)
    assert den == 3 and num.tolist() == [3, -2, 2, 0]
    d = pooled_difference(method, start, draws=2000)
    assert d.difference == pytest.approx((1 - 2 / 3 + 2 / 3) / 4)
    assert (d.pairs, d.trainings, d.reference_trainings) == (4, 3, 1)
    assert (d.favour, d.against) == (2, 1)
    assert d.p == pytest.approx(_brute_force_p(np.array([3, -2, 2])))
    assert d.low <= d.difference <= d.high


def test_a_large_consistent_effect_is_found() -> None:
    rng = np.random.default_rng(2)
    base = rng.random(480) < 0.5
    better = base | (rng.random(480) < 0.2)  # about 48 more pairs, never fewer
    method = np.stack([better, better, better])
    d = pooled_difference(method, np.stack([base, base, base]))
    assert d.p < 1e-6 and d.low > 0 and d.against == 0


def test_bootstrap_is_seeded_and_brackets_the_mean() -> None:
    d = np.random.default_rng(3).choice([-1.0, 0.0, 1.0], size=100, p=[0.1, 0.7, 0.2])
    assert bootstrap_interval(d, seed=5) == bootstrap_interval(d, seed=5)
    low, high = bootstrap_interval(d)
    assert low < d.mean() < high


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="different numbers of pairs"):
        pair_differences(np.ones((2, 5), bool), np.ones((1, 4), bool))
    with pytest.raises(ValueError, match="trainings, pairs"):
        pair_differences(np.ones((2, 2, 2), bool), np.ones((1, 2), bool))


def test_training_experiments_are_the_seed_changes_one_per_seed() -> None:
    from xspec.trainings import training_experiments

    rows = [
        ("workspace", "", 0.0),
        ("ft1", "finetune.train.seed=1", 1.0),
        ("bf16", 'evaluate.bf16="native"', 0.0),  # another change: not a training
        ("both", "finetune.train.seed=2 evaluate.seed=3", 2.0),
        ("ft1b", "finetune.train.seed=1", 1.0),  # the same seed again: counted once
        ("ft2", "finetune.train.seed=2", 2.0),
        ("rerun", "", 0.0),  # the workspace's recipe and seed: a duplicate
    ]
    assert training_experiments(rows) == ["workspace", "ft1", "ft2"]
