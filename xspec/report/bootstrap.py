"""Percentile-bootstrap confidence intervals of success rates, resampling the test pairs."""

from __future__ import annotations

import numpy as np

RESAMPLES = 1000
LEVEL = 0.95


def bootstrap_ci(
    success: np.ndarray, seed: int, resamples: int = RESAMPLES, level: float = LEVEL
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of per-pair outcomes.

    The resampled pair indices depend only on ``seed``, ``resamples`` and the number of pairs,
    so every method evaluated on the same pairs (in the same order) is resampled identically
    (a paired bootstrap) and the interval is reproducible.

    Args:
        success: (P,) bool or 0/1, one outcome per test pair, pairs in a fixed order.
        seed: the generator's seed (the report uses ``evaluate.seed``).
        resamples: number of bootstrap resamples B.
        level: coverage of the interval, e.g. 0.95.

    Returns:
        (low, high), the (1 - level)/2 and (1 + level)/2 quantiles of the B resampled means;
        (nan, nan) without pairs.
    """
    success = np.asarray(success, dtype=np.float64).reshape(-1)
    if len(success) == 0:
        return float("nan"), float("nan")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    index = rng.integers(0, len(success), size=(resamples, len(success)))
    means = success[index].mean(axis=1)
    low, high = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(low), float(high)
