from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from xspec.data.synthetic import FlightConditions, render_pair
from xspec.geometry import mean_corner_error, transform_points_np
from xspec.methods.base import Features
from xspec.params import RansacParams
from xspec.registration.classical import (
    Classical,
    ClassicalResult,
    _opencv_mutual,
    classical_register,
    mutual_nearest_neighbours,
)
from xspec.registration.ransac import robust_homography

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


def _matched_points(
    seed: int, n: int = 400, outliers: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(H, src (n, 2), dst (n, 2), is_inlier (n,)): inliers under a random homography with
    0.5 px noise, outliers uniform, in a 320x256 image."""
    rng = np.random.default_rng(seed)
    H = random_homography(rng, HEIGHT, WIDTH)
    src = rng.uniform(0, [WIDTH, HEIGHT], (n, 2))
    dst = transform_points_np(H, src) + rng.normal(0.0, 0.5, (n, 2))
    bad = rng.permutation(n)[: int(outliers * n)]
    dst[bad] = rng.uniform(0, [WIDTH, HEIGHT], (len(bad), 2))
    inlier = np.ones(n, bool)
    inlier[bad] = False
    return H, src, dst, inlier


ESTIMATOR_NAMES = ("opencv_ransac", "lo_ransac", "magsac", "prosac")


class TestEstimators:
    """The ``estimator`` setting of the classical pipeline (``RansacParams.estimator``)."""

    @pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
    def test_recovers_a_known_homography(self, estimator: str) -> None:
        for seed in range(3):
            H, src, dst, inlier = _matched_points(seed)
            desc = np.eye(len(src), dtype=np.float32)  # match i <-> i, distance 0
            result = classical_register(src, desc, dst, desc, estimator=estimator, seed=seed)
            assert result.ok, result.reason
            assert _ace(result, H) < 1.0, (estimator, seed)
            assert result.inliers.shape == (len(src),)
            # the mask is in the matches' order (PROSAC's reordering undone)
            assert (result.inliers == inlier).mean() > 0.97

    @pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
    def test_deterministic_for_a_seed(self, estimator: str) -> None:
        _, src, dst, _ = _matched_points(7, outliers=0.7)
        quality = np.random.default_rng(0).uniform(size=len(src))
        runs = [
            robust_homography(src, dst, estimator, 3.0, 0.999, 2000, seed, quality)
            for seed in (3, 3, 4, 5, 6)
        ]
        np.testing.assert_array_equal(runs[0].homography, runs[1].homography)
        np.testing.assert_array_equal(runs[0].inliers, runs[1].inliers)
        # the seed reaches the generator: with few iterations, other seeds, other models;
        # not cv2.RANSAC's (OpenCV 5 runs it on a generator cv2.setRNGSeed does not reach)
        few = [robust_homography(src, dst, estimator, 3.0, 0.999, 20, s, quality) for s in range(6)]
        found = {f.homography.tobytes() for f in few if f.homography is not None}
        assert len(found) == 1 if estimator == "opencv_ransac" else len(found) > 1, estimator

    def test_opencv_ransac_is_todays_call(self) -> None:
        _, src, dst, _ = _matched_points(1)
        cv2.setRNGSeed(5)
        H, mask = cv2.findHomography(
            src.reshape(-1, 1, 2), dst.reshape(-1, 1, 2), cv2.RANSAC,
            ransacReprojThreshold=3.0, maxIters=2000, confidence=0.999,
        )  # fmt: skip
        result = robust_homography(src, dst, "opencv_ransac", 3.0, 0.999, 2000, 5)
        np.testing.assert_array_equal(result.homography, H / H[2, 2])
        np.testing.assert_array_equal(result.inliers, mask.ravel().astype(bool))

    @pytest.mark.parametrize(
        ("estimator", "flag"), [("magsac", cv2.USAC_MAGSAC), ("prosac", cv2.USAC_PROSAC)]
    )
    def test_usac_settings_are_the_flags(self, estimator: str, flag: int) -> None:
        """At seed 0 (the flags' fixed generator state) the UsacParams give the flag's result."""
        for seed in range(2):
            _, src, dst, _ = _matched_points(seed, outliers=0.6)
            H, mask = cv2.findHomography(src, dst, flag, 3.0, maxIters=2000, confidence=0.999)
            result = robust_homography(src, dst, estimator, 3.0, 0.999, 2000, 0)
            np.testing.assert_array_equal(result.homography, H)
            np.testing.assert_array_equal(result.inliers, mask.ravel().astype(bool))

    def test_prosac_samples_by_quality(self) -> None:
        """90 % outliers placed first: PROSAC in the given order fails within 200 iterations,
        ranked by a quality that puts the inliers first it finds the model at once."""
        H, src, dst, inlier = _matched_points(3, n=500, outliers=0.9)
        order = np.argsort(inlier, kind="stable")  # outliers first
        src, dst, inlier = src[order], dst[order], inlier[order]
        ranked = robust_homography(src, dst, "prosac", 3.0, 0.999, 200, 0, inlier.astype(float))
        assert ranked.homography is not None
        ace = mean_corner_error(
            torch.from_numpy(ranked.homography)[None], torch.from_numpy(H)[None], (HEIGHT, WIDTH)
        )
        assert ace.item() < 1.0
        assert (ranked.inliers == inlier).mean() > 0.97
        plain = robust_homography(src, dst, "prosac", 3.0, 0.999, 200, 0)
        assert plain.homography is None or (plain.inliers != inlier).sum() > 10

    def test_pipeline_setting_reaches_the_estimator(self) -> None:
        H, src, dst, _ = _matched_points(2)
        desc = np.eye(len(src), dtype=np.float32)
        features = [Features(p, np.ones(len(p), np.float32), desc) for p in (src, dst)]
        for estimator in ESTIMATOR_NAMES:
            est = Classical(RansacParams(estimator=estimator))(*features, (HEIGHT, WIDTH))
            direct = classical_register(src, desc, dst, desc, estimator=estimator)
            np.testing.assert_array_equal(est.homography, direct.homography)

    def test_unknown_estimator_raises(self) -> None:
        _, src, dst, _ = _matched_points(0, n=20)
        desc = np.eye(20, dtype=np.float32)
        with pytest.raises(ValueError, match="estimator 'usac'"):
            classical_register(src, desc, dst, desc, estimator="usac")
        with pytest.raises(ValueError, match="estimator 'MAGSAC'"):
            robust_homography(src, dst, "MAGSAC")

    @pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
    def test_degenerate_points_fail_cleanly(self, estimator: str) -> None:
        kp = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [4.0, 4.0]])
        desc = np.eye(5, dtype=np.float32)
        result = classical_register(kp, desc, kp, desc, estimator=estimator)
        assert not result.ok and result.reason and result.homography is None
        assert result.inliers.shape == (5,) and not result.inliers.any()
