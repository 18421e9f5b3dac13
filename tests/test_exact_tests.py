"""Exact McNemar, Holm's adjusted p and the exact coverage of paired intervals
(xspec.report.exact_tests)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom, norm

from xspec.report.exact_tests import (
    discordance_grid,
    holm_adjusted,
    mcnemar_exact,
    paired_coverage,
    tango_interval,
)


def _wald(b: int, c: int, n: int) -> tuple[float, float]:
    d = (b - c) / n
    se = np.sqrt(max((b + c) / n - d * d, 0.0) / n)
    z = norm.ppf(0.975)
    return d - z * se, d + z * se


def test_mcnemar_is_the_two_sided_binomial_on_discordant_pairs() -> None:
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(3, 3) == pytest.approx(1.0)
    assert mcnemar_exact(0, 6) == pytest.approx(2 * 0.5**6)
    assert mcnemar_exact(1, 9) == pytest.approx(2 * binom.cdf(1, 10, 0.5))
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)
    # The README's former headline: 12 wins, 4 losses is no exact rejection at 0.05.
    assert mcnemar_exact(12, 4) == pytest.approx(0.0768, abs=1e-4)
    with pytest.raises(ValueError, match="discordant"):
        mcnemar_exact(-1, 2)


def test_holm_adjusted_p_values() -> None:
    # Sorted 0.01, 0.03, 0.04 times 3, 2, 1 = 0.03, 0.06, 0.04 -> made monotone: 0.06.
    assert holm_adjusted([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm_adjusted([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    assert holm_adjusted([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm_adjusted([]) == []
    # Reject at 0.05 where the adjusted p is <= 0.05: Holm's steps, stopping at 0.03 > 0.05/2.
    adjusted = holm_adjusted([0.04, 0.01, 0.03, 0.015])
    assert [p <= 0.05 for p in adjusted] == [False, True, False, True]


def test_coverage_of_an_interval_that_always_covers_is_one() -> None:
    cov = paired_coverage(lambda b, c, n: (-1.0, 1.0), 10, discordance_grid(0.1, 0.6))
    assert cov.minimum == pytest.approx(1.0) and cov.mean == pytest.approx(1.0)


def test_exact_coverage_agrees_with_simulation() -> None:
    n, p_win, p_loss = 48, 0.12, 0.04
    exact = paired_coverage(tango_interval, n, [(p_win, p_loss)]).minimum
    rng = np.random.default_rng(0)
    draws = rng.multinomial(n, [p_win, p_loss, 1 - p_win - p_loss], size=4000)
    hits = [lo <= p_win - p_loss <= hi for lo, hi in (tango_interval(b, c, n) for b, c, _ in draws)]
    se = np.sqrt(exact * (1 - exact) / len(draws))
    assert abs(np.mean(hits) - exact) < 4 * se


def testtango_interval_and_wald_coverage_at_the_studys_48_pairs() -> None:
    """The check issue 37 asks for: the report's paired interval at n = 48. Tango's score
    interval is right on average but dips below 95 % (0.937 at p_win 0.12, p_loss 0.04 on
    this grid); the Wald interval, for contrast, undercovers badly."""
    grid = discordance_grid(0.02, 0.5)
    tango = paired_coverage(tango_interval, 48, grid)
    assert tango.points == len(grid) == 350
    assert 0.945 <= tango.mean <= 0.955
    assert 0.93 <= tango.minimum < 0.95
    wald = paired_coverage(_wald, 48, grid)
    assert wald.minimum < 0.7 and wald.mean < 0.94  # 0.620 and 0.937


def test_bad_grid_points_are_refused() -> None:
    with pytest.raises(ValueError, match="probability pair"):
        paired_coverage(tango_interval, 5, [(0.7, 0.6)])
    with pytest.raises(ValueError, match="empty"):
        paired_coverage(tango_interval, 5, [])
