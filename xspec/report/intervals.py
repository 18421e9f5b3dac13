"""Confidence intervals of the report: exact binomial (Clopper–Pearson) intervals of success
rates, and Tango's score interval of the paired difference between two success rates measured on
the same test pairs.

Both are deterministic functions of the counts (no resampling, no seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.stats import binomtest, norm

LEVEL = 0.95

Interval = tuple[float, float]


def clopper_pearson(successes: int, pairs: int, level: float = LEVEL) -> Interval:
    """Exact binomial (Clopper–Pearson) interval of a success rate ``successes / pairs``.

    The interval inverts two one-sided exact binomial tests, so its coverage is at least
    ``level`` for every true rate (it is conservative, never anti-conservative), and it stays
    informative at the boundaries: 0 successes of 48 give [0, 0.0740], not [0, 0].

    Args:
        successes: number of test pairs with a success, 0 <= successes <= pairs.
        pairs: number of test pairs.
        level: coverage, in (0, 1).

    Returns:
        (low, high); (nan, nan) without pairs.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    if pairs == 0:
        return math.nan, math.nan
    ci = binomtest(int(successes), int(pairs)).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class PairedDifference:
    """``method - reference`` success rate on the same pairs, with its interval.

    ``wins``: pairs where the method succeeds and the reference fails; ``losses``: the reverse.
    Only these discordant pairs move the difference: ``difference = (wins - losses) / pairs``.
    """

    difference: float
    low: float
    high: float
    wins: int
    losses: int
    pairs: int


def paired_difference(
    success: np.ndarray, reference: np.ndarray, level: float = LEVEL
) -> PairedDifference:
    """Difference of two success rates on the same test pairs, with Tango's score interval.

    With b = ``wins`` and c = ``losses`` among n pairs, the difference is Δ = (b - c) / n. The
    interval is Tango's asymptotic score interval (Tango 1998, Stat Med 17:891): the set of Δ0
    that the score test of H0: Δ = Δ0 does not reject,

        |b - c - n Δ0| / sqrt(n (2 q(Δ0) + Δ0 (1 - Δ0))) <= z_{(1 + level) / 2},

    where q(Δ0) is the maximum-likelihood estimate of the probability of a loss under H0 (a
    root of a quadratic). Why this interval:

    - it is a paired method: only the discordant pairs enter, so the correlation of two methods
      on the same pairs (both fail on the hard ones) narrows it, as it should; two independent
      intervals would not;
    - at Δ0 = 0 the score statistic is McNemar's, so the interval excludes 0 exactly where
      McNemar's test rejects "equal success rates" at 1 - ``level``;
    - it stays inside [-1, 1] and does not degenerate where this study lives (few or no
      discordant pairs): no discordant pairs among n gives ±z²/(n + z²), ±0.074 for 48 pairs;
      a method that wins on all n pairs gives [(n - z²)/(n + z²), 1], [0.852, 1] for 48;
    - its coverage is close to nominal for small n; Fagerland, Lydersen and Laake (2014, Stat
      Med 33:2850, "Recommended tests and confidence intervals for paired binomial proportions")
      recommend it.

    Rejected alternatives: a paired percentile bootstrap of the difference collapses to [0, 0]
    when no pair is discordant (every resample has Δ = 0) and undercovers with few discordant
    pairs, the defect of the bootstrap intervals the Clopper–Pearson ones replaced; the exact
    conditional interval (Clopper–Pearson for b of b + c, mapped to Δ) conditions on b + c and
    then has to plug in (b + c) / n, ignoring that count's uncertainty; it is undefined without
    discordant pairs and covers poorly (Newcombe 1998, Stat Med 17:2635).

    Args:
        success: (P,) bool, the method's success per test pair.
        reference: (P,) bool, the reference method's success on the same pairs, same order.
        level: coverage, in (0, 1).

    Returns:
        The difference, its interval and the discordant counts; nan difference and interval
        without pairs.
    """
    success = np.asarray(success, dtype=bool).reshape(-1)
    reference = np.asarray(reference, dtype=bool).reshape(-1)
    if success.shape != reference.shape:
        raise ValueError(
            f"paired outcomes differ in length: {success.shape[0]} and {reference.shape[0]}"
        )
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    n = int(success.shape[0])
    b = int(np.count_nonzero(success & ~reference))
    c = int(np.count_nonzero(~success & reference))
    if n == 0:
        return PairedDifference(math.nan, math.nan, math.nan, 0, 0, 0)
    z = float(norm.ppf((1.0 + level) / 2.0))
    estimate = (b - c) / n

    def score(delta: float) -> float:
        # Tango's statistic; decreasing in delta, 0 at the estimate.
        quad_b = -b - c + (2 * n - b + c) * delta
        quad_c = -c * delta * (1.0 - delta)
        disc = max(quad_b * quad_b - 8.0 * n * quad_c, 0.0)
        loss = (math.sqrt(disc) - quad_b) / (4.0 * n)
        variance = n * (2.0 * loss + delta * (1.0 - delta))
        numerator = b - c - n * delta
        if variance <= 0.0 or numerator == 0.0:
            return 0.0 if numerator == 0.0 else math.copysign(math.inf, numerator)
        return numerator / math.sqrt(variance)

    edge = 1e-12
    low = -1.0 if b - c == -n else brentq(lambda d: score(d) - z, -1.0 + edge, estimate)
    high = 1.0 if b - c == n else brentq(lambda d: score(d) + z, estimate, 1.0 - edge)
    return PairedDifference(estimate, float(low), float(high), b, c, n)
