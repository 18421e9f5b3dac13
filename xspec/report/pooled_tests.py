"""Paired comparisons pooled over several trainings of each method, with the test pair as the
cluster.

Trainings of one recipe that differ only in their seed are evaluated on the same test pairs, so
their outcomes are correlated through the pairs: a pair one training registers, another often
does too. Counting each (training, pair) as an independent matched pair (a stratified McNemar
over trainings) would overstate the evidence. Here the unit is the test pair, as in the
clustered matched-pair analyses of Obuchowski (1998, Stat Med 17:1495) and Durkalski et al.
(2003, Stat Med 22:2417):

- for pair i, ``d_i`` = (share of the method's trainings that succeed on it) - (share of the
  reference's trainings that do); the pooled difference is the mean of ``d_i``;
- the test is Fisher's randomization test of the paired design: under "the method and the
  reference are exchangeable on every pair" each ``d_i`` is as likely to be ``-d_i``, so the
  null distribution of ``sum_i d_i`` is that of ``sum_i s_i d_i`` with independent fair signs
  ``s_i``. It is computed exactly, by convolution over the pairs (the ``d_i`` are multiples of
  ``1 / (K K_ref)``), so it holds its level at any number of pairs. With one training of each
  it is the exact conditional McNemar test (:func:`xspec.report.exact_tests.mcnemar_exact`);
- the interval is the percentile bootstrap of the mean of ``d_i`` over resampled test pairs
  (each pair keeps all its trainings), whose coverage at the study's size is measured by
  simulation (``scripts/pooled_interval_coverage.py``), not assumed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEVEL = 0.95


@dataclass(frozen=True)
class PooledDifference:
    """One method against a reference over K and K_ref trainings on the same n test pairs.

    Attributes:
        pairs: n.
        trainings, reference_trainings: K, K_ref.
        difference: mean over pairs of ``d_i`` (success rate of the method minus the
            reference's, each averaged over its trainings).
        low, high: the percentile bootstrap interval of ``difference``.
        p: two-sided exact randomization (sign-flip) p-value.
        favour, against: pairs with ``d_i > 0`` and ``d_i < 0``.
    """

    pairs: int
    trainings: int
    reference_trainings: int
    difference: float
    low: float
    high: float
    p: float
    favour: int
    against: int


def _outcomes(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"{name}: expected (trainings, pairs) outcomes, got shape {x.shape}")
    return x.astype(bool)


def pair_differences(method: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, int]:
    """(K, n) and (K_ref, n) bool -> ((n,) int numerators of ``d_i``, denominator K * K_ref).

    ``d_i = numerators[i] / denominator`` exactly (integers: no rounding in the test).
    """
    method, reference = _outcomes(method, "method"), _outcomes(reference, "reference")
    if method.shape[1] != reference.shape[1]:
        raise ValueError(
            f"method and reference were scored on different numbers of pairs "
            f"({method.shape[1]} and {reference.shape[1]})"
        )
    k, k_ref = method.shape[0], reference.shape[0]
    numerators = method.sum(0).astype(np.int64) * k_ref - reference.sum(0).astype(np.int64) * k
    return numerators, k * k_ref


def sign_flip_p(numerators: np.ndarray) -> float:
    """Two-sided exact p of the randomization test on integer paired differences.

    P(|sum_i s_i a_i| >= |sum_i a_i|) with independent fair signs ``s_i``, by convolving the
    pairs' two-point distributions on the integers (O(n * sum |a_i|)).

    Args:
        numerators: (n,) int, the scaled paired differences ``a_i`` (zeros drop out).
    """
    a = np.abs(np.asarray(numerators, np.int64).reshape(-1))
    a = a[a != 0]
    if len(a) == 0:
        return 1.0
    total = int(a.sum())
    observed = abs(int(np.asarray(numerators, np.int64).sum()))
    # dist[j] = P(sum of s_i a_i = j - total); exact in float64 for the study's sizes
    # (probabilities are multiples of 2^-n, summed; relative error ~1e-15).
    dist = np.zeros(2 * total + 1)
    dist[total] = 1.0
    for value in a:
        v = int(value)
        shifted = np.zeros_like(dist)
        shifted[: len(dist) - v] += dist[v:]
        shifted[v:] += dist[: len(dist) - v]
        dist = 0.5 * shifted
    values = np.arange(-total, total + 1)
    return float(min(1.0, dist[np.abs(values) >= observed].sum()))


def bootstrap_interval(
    d: np.ndarray, draws: int = 10000, seed: int = 0, level: float = LEVEL
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of the paired differences ``d`` (n,), over
    pairs resampled with replacement; seeded, so the same numbers give the same interval."""
    d = np.asarray(d, np.float64).reshape(-1)
    if len(d) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = np.empty(draws)
    for start in range(0, draws, 1000):
        stop = min(draws, start + 1000)
        idx = rng.integers(0, len(d), size=(stop - start, len(d)))
        means[start:stop] = d[idx].mean(1)
    alpha = 1.0 - level
    low, high = np.quantile(means, [alpha / 2, 1 - alpha / 2])
    return float(low), float(high)


def pooled_difference(
    method: np.ndarray, reference: np.ndarray, draws: int = 10000, seed: int = 0
) -> PooledDifference:
    """The pooled paired comparison of ``method`` (K, n) against ``reference`` (K_ref, n).

    Args:
        method: bool successes, one row per training of the method, one column per test pair.
        reference: the same for the reference (one row when it was trained once, e.g. the
            pretrained start every fine-tuning began from).
        draws, seed: of the bootstrap interval.
    """
    method, reference = _outcomes(method, "method"), _outcomes(reference, "reference")
    numerators, denominator = pair_differences(method, reference)
    d = numerators / denominator
    low, high = bootstrap_interval(d, draws, seed)
    k, k_ref = len(method), len(reference)
    return PooledDifference(
        pairs=len(d),
        trainings=k,
        reference_trainings=k_ref,
        difference=float(d.mean()) if len(d) else float("nan"),
        low=low,
        high=high,
        p=sign_flip_p(numerators),
        favour=int((numerators > 0).sum()),
        against=int((numerators < 0).sum()),
    )
