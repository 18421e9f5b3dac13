"""Exact paired tests, Holm's correction, and the exact coverage of a paired interval.

Two methods scored on the same n test pairs differ only on their discordant pairs: ``wins``
(the method succeeds where the other fails) and ``losses`` (the reverse). Under "equal success
rates" each discordant pair is a win with probability 1/2 whatever the concordant pairs do, so
the exact conditional McNemar test is a binomial test on the ``wins + losses`` discordant pairs.
It holds its level at any n. An asymptotic interval does not have to: :func:`paired_coverage`
computes an interval's coverage at the study's n exactly, by enumerating every outcome.

The report's paired tables (:mod:`xspec.report.tables`) are decided by these tests.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest, multinomial

from xspec.report.intervals import paired_difference

# (wins, losses, pairs) -> (low, high) interval of the paired difference (wins - losses) / pairs.
PairedInterval = Callable[[int, int, int], tuple[float, float]]


def tango_interval(wins: int, losses: int, pairs: int) -> tuple[float, float]:
    """The report's paired interval (Tango's score interval, :func:`paired_difference`) from the
    counts alone, as a :data:`PairedInterval`."""
    success, reference = np.zeros(pairs, bool), np.zeros(pairs, bool)
    success[:wins], reference[wins : wins + losses] = True, True
    d = paired_difference(success, reference)
    return d.low, d.high


def mcnemar_exact(wins: int, losses: int) -> float:
    """Two-sided exact conditional McNemar p: binomial(wins + losses, 1/2) on the discordant
    pairs (1.0 without discordant pairs)."""
    if wins < 0 or losses < 0:
        raise ValueError(f"discordant counts must be >= 0, got {wins} and {losses}")
    n = wins + losses
    return 1.0 if n == 0 else float(binomtest(wins, n, 0.5).pvalue)


def holm_adjusted(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in input order: reject where adjusted p <= alpha.

    The i-th smallest of m p-values is multiplied by m - i (i from 0), the results made
    non-decreasing in that order and capped at 1 (Holm 1979, Scand J Stat 6:65). Controls the
    family-wise error rate under any dependence between the tests.
    """
    m = len(pvalues)
    order = sorted(range(m), key=lambda i: pvalues[i])
    adjusted = [1.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * float(pvalues[i])))
        adjusted[i] = running
    return adjusted


@dataclass(frozen=True)
class Coverage:
    """Exact coverage of an interval over a grid of true (win, loss) probabilities.

    Attributes:
        pairs: n.
        minimum, mean: over the grid's points.
        worst: the (win, loss) probabilities of the minimum.
        points: number of grid points.
    """

    pairs: int
    minimum: float
    mean: float
    worst: tuple[float, float]
    points: int


def paired_coverage(
    interval: PairedInterval, pairs: int, grid: Iterable[tuple[float, float]]
) -> Coverage:
    """The probability that ``interval`` covers the true difference, exactly, at each grid point.

    For true probabilities (p_win, p_loss) of a discordant pair of each kind the counts
    (wins, losses, concordant) are multinomial(n; p_win, p_loss, 1 - p_win - p_loss); the
    coverage is the summed probability of the outcomes whose interval holds p_win - p_loss.
    Every outcome's interval is computed once ((n + 1)(n + 2) / 2 of them).

    Args:
        interval: (wins, losses, pairs) -> (low, high).
        pairs: n, the number of test pairs.
        grid: (p_win, p_loss) with p_win, p_loss >= 0 and p_win + p_loss <= 1.
    """
    outcomes = [(b, c) for b in range(pairs + 1) for c in range(pairs + 1 - b)]
    bounds = np.array([interval(b, c, pairs) for b, c in outcomes], dtype=np.float64)
    counts = np.array([(b, c, pairs - b - c) for b, c in outcomes])
    coverages, points = [], []
    for p_win, p_loss in grid:
        if p_win < 0 or p_loss < 0 or p_win + p_loss > 1 + 1e-12:
            raise ValueError(f"grid point ({p_win}, {p_loss}) is not a probability pair")
        rest = max(0.0, 1.0 - p_win - p_loss)
        probability = multinomial.pmf(counts, pairs, [p_win, p_loss, rest])
        delta = p_win - p_loss
        covered = (bounds[:, 0] <= delta + 1e-12) & (delta - 1e-12 <= bounds[:, 1])
        coverages.append(float(probability[covered].sum()))
        points.append((float(p_win), float(p_loss)))
    if not coverages:
        raise ValueError("the grid is empty")
    worst = int(np.argmin(coverages))
    return Coverage(pairs, coverages[worst], float(np.mean(coverages)), points[worst], len(points))


def discordance_grid(step: float = 0.02, max_discordant: float = 0.5) -> list[tuple[float, float]]:
    """(p_win, p_loss) on a lattice of ``step`` with p_win + p_loss <= ``max_discordant``: the
    region the study's comparisons live in (a few to half of the pairs discordant)."""
    ticks = np.arange(0.0, max_discordant + 1e-9, step)
    return [(a, b) for a in ticks for b in ticks if 0 < a + b <= max_discordant + 1e-9]
