from __future__ import annotations

import math

import numpy as np
import pytest

from xspec.evaluation.feature_metrics import (
    correct_matches,
    correspondences,
    drop_border_targets,
    matching_score,
    mean_matching_accuracy,
    repeatability,
    shared_view,
    valid_targets,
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

    def test_target_keypoints_are_judged_in_the_source_frame(self):
        """MultiPoint's compute_repeatability_multispectral: H halves, so a target point 2 px
        (target) from H q_s is 4 px from q_s in the source. Source direction: 2 <= 3, repeated;
        target direction: 4 > 3, not (SuperPoint's target frame would repeat both)."""
        H = np.diag([0.5, 0.5, 1.0])
        kp_s = np.array([[40.0, 40.0]])
        kp_t = np.array([[22.0, 20.0]])  # H q_s = (20, 20)
        assert repeatability(kp_s, kp_t, H, SIZE) == 0.5
        assert repeatability(kp_s, kp_t, H, SIZE, threshold=4.0) == 1.0


class TestBorderMask:
    def test_valid_targets_are_those_whose_preimage_is_in_the_source(self):
        H = _translation(30.0, 0.0)  # target x < 30 is the mirrored border
        kp_t = np.array([[10.0, 50.0], [31.0, 50.0], [119.0, 99.0]])
        assert valid_targets(kp_t, H, SIZE).tolist() == [False, True, True]

    def test_drop_border_targets_reindexes_the_kept_matches(self):
        kp_t = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
        valid = np.array([False, True, False, True])
        matches = np.array([[0, 0], [1, 1], [2, 3], [3, 2]])
        distances = np.array([0.1, 0.2, 0.3, 0.4])
        kept, m, d = drop_border_targets(kp_t, matches, distances, valid)
        assert kept.tolist() == [[1.0, 1.0], [3.0, 3.0]]
        assert m.tolist() == [[1, 0], [2, 1]] and d.tolist() == [0.2, 0.3]
        assert (kept[m[:, 1]] == kp_t[matches[[1, 2], 1]]).all()

    def test_no_match(self):
        kept, m, d = drop_border_targets(_grid(), np.zeros((0, 2)), np.zeros(0), np.ones(16, bool))
        assert len(kept) == 16 and m.shape == (0, 2) and d.shape == (0,)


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


class TestCorrespondences:
    def test_known_answer_both_directions(self):
        """H doubles: s0 -> (20, 20) on t0; s1 -> (40, 20), 4 target px from t1; s2 -> (200,
        200) far from every target point. Back in the source: t1 -> (22, 10), 2 px from s1."""
        H = np.diag([2.0, 2.0, 1.0])
        kp_s = np.array([[10.0, 10.0], [20.0, 10.0], [100.0, 100.0]])
        kp_t = np.array([[20.0, 20.0], [44.0, 20.0]])
        assert correspondences(kp_s, kp_t, H) == 1
        assert correspondences(kp_s, kp_t, H, threshold=4.0) == 2
        assert correspondences(kp_t, kp_s, np.linalg.inv(H)) == 2

    def test_counts_outside_the_common_view_and_never_infinity(self):
        """Every detection counts (as MultiPoint); a point sent to infinity never does."""
        far = np.array([[500.0, 500.0]])
        assert correspondences(far, far, np.eye(3)) == 1  # outside SIZE, still counted
        H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # x = 0 -> infinity
        assert correspondences(np.array([[0.0, 5.0]]), np.array([[0.0, 5.0]]), H) == 0

    def test_empty(self):
        assert correspondences(np.zeros((0, 2)), _grid(), np.eye(3)) == 0
        assert correspondences(_grid(), np.zeros((0, 2)), np.eye(3)) == 0

    def test_a_correct_match_is_a_correspondence(self):
        """Same threshold, same arithmetic: the source keypoint of every correct match counts."""
        rng = np.random.default_rng(0)
        kp_s, kp_t = rng.uniform(0, 100, (200, 2)), rng.uniform(0, 100, (200, 2))
        H = np.array([[1.1, 0.05, 3.0], [-0.02, 0.9, -2.0], [1e-4, 2e-4, 1.0]])
        matches = np.stack([np.arange(200), rng.permutation(200)], 1)
        correct = correct_matches(kp_s, kp_t, matches, H, 10.0)
        assert correct.any()
        for i in matches[correct, 0]:
            assert correspondences(kp_s[i : i + 1], kp_t, H, 10.0) == 1


class TestMatchingScore:
    def test_known_answer(self):
        """Each direction's own correct matches over its own counted detections."""
        correct = np.array([True, False, True])
        correct_source = np.array([True, False, False])
        assert matching_score(correct, correct_source, 4, 8) == pytest.approx(0.5 * (2 / 4 + 1 / 8))

    def test_a_direction_without_detections_scores_zero(self):
        """As MultiPoint, which appends 0.0 for such an image rather than skipping it."""
        ok = np.array([True])
        assert matching_score(ok, ok, 0, 4) == pytest.approx(0.5 * 0.25)
        assert matching_score(np.zeros(0, bool), np.zeros(0, bool), 0, 0) == 0.0


class TestMeanMatchingAccuracy:
    def test_known_answer(self):
        assert mean_matching_accuracy(np.array([True, False, True, True])) == 0.75

    def test_no_match_is_nan(self):
        assert math.isnan(mean_matching_accuracy(np.zeros(0, bool)))


class TestNearestDistance:
    def test_the_exact_distances_of_all_pairs(self):
        """The k-d tree gives each point's nearest distance as the N x K differences do, bit
        for bit, and inf for a point that is not finite or when there is no finite target."""
        from xspec.evaluation.feature_metrics import _nearest_distance

        rng = np.random.default_rng(3)
        a, b = rng.uniform(0, 640, (900, 2)), rng.uniform(0, 640, (700, 2))
        b[::7] = np.round(b[::7])  # exact ties with a's copies below
        a[:50] = b[::7][:50]  # zero distances
        every = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(axis=1)
        np.testing.assert_array_equal(_nearest_distance(a, b), every)
        a[3], a[4] = [np.inf, 1.0], [np.nan, 2.0]
        b_bad = np.concatenate([b, [[np.inf, np.inf], [np.nan, 0.0]]])
        got = _nearest_distance(a, b_bad)
        assert np.isinf(got[3]) and np.isinf(got[4])
        np.testing.assert_array_equal(np.delete(got, [3, 4]), np.delete(every, [3, 4]))
        assert np.isinf(_nearest_distance(a, np.full((2, 2), np.nan))).all()
        assert _nearest_distance(np.zeros((0, 2)), b).shape == (0,)
