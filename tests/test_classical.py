from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from xspec.data.synthetic import FlightConditions, render_pair
from xspec.geometry import mean_corner_error, transform_points_np
from xspec.registration.classical import (
    ClassicalResult,
    _opencv_mutual,
    classical_register,
    mutual_nearest_neighbours,
)

HEIGHT, WIDTH = 256, 320
FLIGHT = FlightConditions("t", 12.0, "test", 1)


def random_homography(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A mild random homography (3, 3) float64: corners moved by up to 8 % of the image size,
    then rotated by up to +-20 degrees and scaled by [0.85, 1.15] about the centre."""
    src = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], np.float64)
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    jitter = rng.uniform(-0.08, 0.08, size=(4, 2)) * np.array([width, height])
    angle, scale = np.deg2rad(rng.uniform(-20.0, 20.0)), rng.uniform(0.85, 1.15)
    rot = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    dst = (src + jitter - centre) @ rot.T + centre
    return cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))


def _uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)


def _features(detector, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    keypoints, desc = detector.detectAndCompute(image, None)
    return np.array([k.pt for k in keypoints], np.float64).reshape(-1, 2), desc


def _visible_pair(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(source uint8, target uint8, H source -> target) of a visible image and its warp."""
    optical = render_pair(seed, FLIGHT, HEIGHT, WIDTH).optical
    H = random_homography(np.random.default_rng(seed), HEIGHT, WIDTH)
    warped = cv2.warpPerspective(optical, H, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR)
    return _uint8(optical), _uint8(warped), H


def _ace(result: ClassicalResult, H: np.ndarray) -> float:
    estimate = result.homography if result.ok else np.eye(3)
    ace = mean_corner_error(
        torch.from_numpy(estimate)[None],
        torch.from_numpy(H)[None],
        (HEIGHT, WIDTH),
        torch.tensor([result.ok]),
    )
    return ace.item()


class TestMutualNearestNeighbours:
    def test_float_known_answer(self):
        desc_s = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]], np.float32)
        desc_t = np.array([[1.1, 0.0], [0.0, 0.2], [9.0, 9.0], [8.0, 8.0]], np.float32)
        matches, distances = mutual_nearest_neighbours(desc_s, desc_t, binary=False)
        # source 2's nearest is target 3, whose nearest is source 2: mutual; target 2 is not.
        assert matches.tolist() == [[0, 1], [1, 0], [2, 3]]
        assert matches.dtype == np.int64
        np.testing.assert_allclose(distances, [0.2, 0.1, np.hypot(3.0, 3.0)], rtol=1e-6)

    def test_not_mutual_dropped(self):
        desc_s = np.array([[0.0], [0.1]], np.float32)
        desc_t = np.array([[0.05]], np.float32)
        matches, _ = mutual_nearest_neighbours(desc_s, desc_t)
        assert len(matches) == 1

    def test_hamming_on_orb(self):
        source, target, H = _visible_pair(3)
        orb = cv2.ORB_create(500)
        kp_s, desc_s = _features(orb, source)
        kp_t, desc_t = _features(orb, target)
        matches, distances = mutual_nearest_neighbours(desc_s, desc_t, binary=True)
        assert len(matches) > 20
        assert np.all(distances == np.round(distances)) and distances.max() <= 256
        # the Hamming distance of the first match, by hand
        bits = np.unpackbits(desc_s[matches[0, 0]] ^ desc_t[matches[0, 1]]).sum()
        assert distances[0] == bits
        # both directions agree: each source and target index appears once
        assert len(np.unique(matches[:, 0])) == len(np.unique(matches[:, 1])) == len(matches)
        warped = transform_points_np(H, kp_s[matches[:, 0]])
        error = np.linalg.norm(warped - kp_t[matches[:, 1]], axis=1)
        assert np.mean(error < 3.0) > 0.3

    def test_empty(self):
        matches, distances = mutual_nearest_neighbours(
            np.zeros((0, 8), np.float32), np.ones((3, 8), np.float32)
        )
        assert matches.shape == (0, 2) and distances.shape == (0,)

    @pytest.mark.parametrize("case", ["unit", "sift_like", "duplicates", "near_ties"])
    def test_float_matches_are_opencv_bfmatchers_bit_for_bit(self, case):
        rng = np.random.default_rng(7)
        if case == "sift_like":  # 128-D, integers 0-255: many exactly equal distances
            desc_s = rng.integers(0, 12, (700, 128)).astype(np.float32) * 21
            desc_t = rng.integers(0, 12, (650, 128)).astype(np.float32) * 21
        else:
            desc_s = rng.standard_normal((1500, 64)).astype(np.float32)
            desc_t = desc_s[rng.permutation(1500)[:1300]] + 0.4 * rng.standard_normal((1300, 64))
            desc_t = desc_t.astype(np.float32)
            desc_s /= np.linalg.norm(desc_s, axis=1, keepdims=True)
            desc_t /= np.linalg.norm(desc_t, axis=1, keepdims=True)
        if case == "duplicates":  # every target twice: BFMatcher keeps the first index
            desc_t = np.concatenate([desc_t, desc_t])
        if case == "near_ties":  # second copies one float32 step away from the first
            desc_t = np.concatenate([desc_t, np.nextafter(desc_t, np.float32(2))])
        ours = mutual_nearest_neighbours(desc_s, desc_t)
        theirs = _opencv_mutual(desc_s, desc_t, binary=False)  # BFMatcher(crossCheck=True)
        assert len(theirs[0]) > 100
        np.testing.assert_array_equal(ours[0], theirs[0])
        np.testing.assert_array_equal(ours[1], theirs[1])  # the same floats, not just close

    def test_binary_needs_uint8(self):
        with pytest.raises(ValueError, match="uint8"):
            mutual_nearest_neighbours(np.zeros((2, 4)), np.zeros((2, 4)), binary=True)


class TestClassicalRegister:
    def test_sift_visible_pairs(self):
        sift = cv2.SIFT_create()
        errors = []
        for seed in range(8):
            source, target, H = _visible_pair(seed)
            kp_s, desc_s = _features(sift, source)
            kp_t, desc_t = _features(sift, target)
            result = classical_register(kp_s, desc_s, kp_t, desc_t)
            if result.ok:
                assert result.homography.shape == (3, 3)
                assert result.homography[2, 2] == pytest.approx(1.0)
                assert result.inliers.shape == (result.n_matches,)
                assert result.n_inliers >= 4
            errors.append(_ace(result, H))
        assert np.mean(np.array(errors) < 2.0) >= 7 / 8, errors

    def test_deterministic(self):
        sift = cv2.SIFT_create()
        source, target, _ = _visible_pair(1)
        kp_s, desc_s = _features(sift, source)
        kp_t, desc_t = _features(sift, target)
        a = classical_register(kp_s, desc_s, kp_t, desc_t, seed=5)
        b = classical_register(kp_s, desc_s, kp_t, desc_t, seed=5)
        np.testing.assert_array_equal(a.homography, b.homography)
        np.testing.assert_array_equal(a.inliers, b.inliers)

    def test_constant_image_fails_cleanly(self):
        sift = cv2.SIFT_create()
        source, _, _ = _visible_pair(0)
        blank = np.full((HEIGHT, WIDTH), 128, np.uint8)
        kp_s, desc_s = _features(sift, source)
        kp_t, desc_t = _features(sift, blank)
        if desc_t is None:  # OpenCV gives None for no keypoints
            desc_t = np.zeros((0, 128), np.float32)
        result = classical_register(kp_s, desc_s, kp_t, desc_t)
        assert not result.ok and result.homography is None
        assert result.reason.startswith("fewer than 4 matches")
        assert result.matches.shape == (0, 2) and result.inliers.shape == (0,)
        assert np.isinf(_ace(result, np.eye(3)))

    def test_no_consensus_fails_cleanly(self):
        # Four matches, three of them collinear: no valid minimal sample.
        kp = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
        desc = np.eye(4, dtype=np.float32)
        result = classical_register(kp, desc, kp, desc)
        assert not result.ok and result.reason
        assert result.n_matches == 4

    def test_orb_binary(self):
        orb = cv2.ORB_create(1000)
        source, target, H = _visible_pair(2)
        kp_s, desc_s = _features(orb, source)
        kp_t, desc_t = _features(orb, target)
        result = classical_register(kp_s, desc_s, kp_t, desc_t, binary=True)
        assert result.ok, result.reason
        assert _ace(result, H) < 5.0

    def test_mismatched_counts_raise(self):
        with pytest.raises(ValueError, match="kp_s"):
            classical_register(
                np.zeros((3, 2)), np.zeros((4, 8)), np.zeros((4, 2)), np.zeros((4, 8))
            )
