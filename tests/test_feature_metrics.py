from __future__ import annotations

import math

import numpy as np
import pytest

from xspec.evaluation.feature_metrics import (
    average_precision,
    correct_matches,
    matching_score,
    mean_average_precision,
    mean_matching_accuracy,
    repeatability,
    shared_view,
    success_rates,
)

SIZE = (100, 120)  # (H, W)


def _translation(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def _grid(n: int = 4) -> np.ndarray:
    """(n * n, 2) well-spread points inside SIZE."""
    xs, ys = np.meshgrid(np.linspace(20, 100, n), np.linspace(20, 80, n))
    return np.stack([xs.ravel(), ys.ravel()], -1)


class TestSharedView:
    def test_outside_not_counted(self):
        kp = np.array([[10.0, 10.0], [110.0, 50.0]])
        inside_s, inside_t = shared_view(kp, kp, _translation(20.0, 0.0), SIZE)
        assert inside_s.tolist() == [True, False]  # 110 + 20 leaves the 120-wide target
        assert inside_t.tolist() == [False, True]  # 10 - 20 leaves the source


class TestRepeatability:
    def test_identical_identity(self):
        kp = _grid()
        assert repeatability(kp, kp, np.eye(3), SIZE) == 1.0

    def test_half_moved(self):
        kp_s = _grid()
        kp_t = kp_s.copy()
        kp_t[::2] += np.array([10.0, 0.0])  # 8 of 16 moved 10 px, all still inside
        # Moved target points have no source point within 3 px and vice versa: 8 + 8 of 32.
        assert repeatability(kp_s, kp_t, np.eye(3), SIZE) == 0.5

    def test_warped(self):
        H = _translation(5.0, -3.0)
        kp_s = _grid()
        kp_t = kp_s + np.array([5.0, -3.0]) + 0.5  # within 3 px after warping
        assert repeatability(kp_s, kp_t, H, SIZE) == 1.0
        assert repeatability(kp_s, kp_t, H, SIZE, threshold=0.5) == 0.0

    def test_outside_not_counted(self):
        H = _translation(30.0, 0.0)
        kp_s = np.array([[20.0, 50.0], [100.0, 50.0]])  # the second lands at x = 130: outside
        kp_t = np.array([[50.0, 50.0], [5.0, 50.0]])  # the second comes from x = -25: outside
        # Counted: one source and one target keypoint, both repeated.
        assert repeatability(kp_s, kp_t, H, SIZE) == 1.0

    def test_nothing_counted_is_nan(self):
        kp = np.array([[110.0, 50.0]])
        assert math.isnan(repeatability(kp, np.zeros((0, 2)), _translation(30.0, 0.0), SIZE))


class TestCorrectMatches:
    def test_known_answer(self):
        H = _translation(2.0, 0.0)
        kp_s = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0]])
        kp_t = np.array([[12.0, 10.0], [22.0, 24.0], [32.0, 33.0], [0.0, 0.0]])
        matches = np.array([[0, 0], [1, 1], [2, 2], [0, 3]])
        # errors: 0, 4, 3, |(12, 10)| -> threshold 3 keeps the first and third
        assert correct_matches(kp_s, kp_t, matches, H).tolist() == [True, False, True, False]
        assert correct_matches(kp_s, kp_t, matches, H, threshold=4.0).tolist() == [
            True,
            True,
            True,
            False,
        ]

    def test_no_matches(self):
        out = correct_matches(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((0, 2)), np.eye(3))
        assert out.shape == (0,) and out.dtype == bool


class TestMatchingScore:
    def test_known_answer(self):
        correct = np.array([True, False, True])
        assert matching_score(correct, 4, 8) == pytest.approx(0.5 * (2 / 4 + 2 / 8))

    def test_no_detection(self):
        assert math.isnan(matching_score(np.zeros(0, bool), 0, 0))


class TestMeanMatchingAccuracy:
    def test_known_answer(self):
        assert mean_matching_accuracy(np.array([True, False, True, True])) == 0.75

    def test_no_match_is_nan(self):
        assert math.isnan(mean_matching_accuracy(np.zeros(0, bool)))


class TestAveragePrecision:
    def test_perfect_ranking(self):
        distances = np.array([0.1, 0.2, 0.3, 0.9, 1.0])
        correct = np.array([True, True, True, False, False])
        assert average_precision(distances, correct) == 1.0

    def test_mixed_ranking(self):
        # Ranked by distance: correct, wrong, correct -> (1 + 2/3) / 2.
        distances = np.array([0.5, 0.1, 0.3])
        correct = np.array([True, True, False])
        assert average_precision(distances, correct) == pytest.approx((1 + 2 / 3) / 2)

    def test_none_correct(self):
        assert average_precision(np.array([0.1, 0.2]), np.array([False, False])) == 0.0

    def test_empty_is_nan(self):
        assert math.isnan(average_precision(np.zeros(0), np.zeros(0, bool)))

    def test_map_pools_pairs(self):
        d1, c1 = np.array([0.1, 0.7, 0.4]), np.array([True, False, True])
        d2, c2 = np.array([0.2, 0.3]), np.array([False, True])
        pooled = average_precision(np.concatenate([d1, d2]), np.concatenate([c1, c2]))
        assert mean_average_precision([d1, d2], [c1, c2]) == pytest.approx(pooled)
        # ranking 0.1 T, 0.2 F, 0.3 T, 0.4 T, 0.7 F
        assert pooled == pytest.approx((1 + 2 / 3 + 3 / 4) / 3)
        assert pooled != pytest.approx(
            0.5 * (average_precision(d1, c1) + average_precision(d2, c2))
        )


class TestSuccessRates:
    def test_known_answer(self):
        ace = np.array([1.0, 2.0, 4.0, 9.0, 30.0, np.inf, np.inf, 0.5])
        rates = success_rates(ace)
        assert rates == {2.0: 2 / 8, 5.0: 4 / 8, 10.0: 5 / 8, 25.0: 5 / 8}

    def test_custom_thresholds(self):
        assert success_rates(np.array([np.inf, 3.0]), thresholds=(100,)) == {100.0: 0.5}
