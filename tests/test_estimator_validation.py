"""The statistics of scripts/estimator_validation.py: exact McNemar and Holm's step-down."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from scipy.stats import binom


def _script():
    path = Path(__file__).resolve().parents[1] / "scripts" / "estimator_validation.py"
    spec = importlib.util.spec_from_file_location("estimator_validation", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_mcnemar_is_the_two_sided_binomial_on_discordant_pairs() -> None:
    mcnemar_p = _script().mcnemar_p
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(3, 3) == pytest.approx(1.0)
    # 0 wins of 6 discordant pairs: 2 * (1/2)^6.
    assert mcnemar_p(0, 6) == pytest.approx(2 * 0.5**6)
    assert mcnemar_p(1, 9) == pytest.approx(2 * binom.cdf(1, 10, 0.5))
    assert mcnemar_p(9, 1) == mcnemar_p(1, 9)


def test_holm_steps_down_and_stops_at_the_first_acceptance() -> None:
    holm = _script().holm
    # Sorted 0.01, 0.015, 0.02, 0.03 against 0.05 / 4, / 3, / 2, / 1: all rejected.
    assert holm([0.03, 0.01, 0.02, 0.015]) == [True, True, True, True]
    # 0.03 > 0.05 / 2 stops the steps: 0.04 is kept although it is below 0.05.
    assert holm([0.04, 0.01, 0.03, 0.015]) == [False, True, False, True]
    assert holm([0.2, 0.001]) == [False, True]
    assert holm([0.03, 0.03]) == [False, False]  # 0.03 > 0.05 / 2
