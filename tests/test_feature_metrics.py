from __future__ import annotations

import math

import numpy as np
import pytest

from xspec.evaluation.feature_metrics import (
    correct_matches,
    matching_score,
    mean_matching_accuracy,
    repeatability,
    shared_view,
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
