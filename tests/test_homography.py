from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from xspec.data.homography import (
    homography_from_points,
    points_inside,
    sample_homography,
    sample_patch,
    warp_image,
    warp_pixels,
)
from xspec.geometry import transform_points_np
from xspec.params import HomographyParams

H_, W_ = 240, 320
CORNERS = np.array([[-0.5, -0.5], [-0.5, H_ - 0.5], [W_ - 0.5, H_ - 0.5], [W_ - 0.5, -0.5]])
STILL = HomographyParams(perspective=0.0, scaling=0.0, rotation=0.0, translation=False)


def translation(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def area(quad: np.ndarray) -> float:
    x, y = quad[:, 0], quad[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


def turns(quad: np.ndarray) -> np.ndarray:
    """z of the cross product at each vertex: all of one sign for a convex quadrilateral."""
    a = np.roll(quad, -1, axis=0) - quad
    b = np.roll(quad, -2, axis=0) - np.roll(quad, -1, axis=0)
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


class TestSampleHomography:
    def test_no_perturbation_is_centred_zoom(self):
        H = sample_homography(np.random.default_rng(0), H_, W_, STILL)
        r = STILL.patch_ratio
        cx, cy = (W_ - 1) / 2, (H_ - 1) / 2
        expected = np.array([[1 / r, 0, cx * (1 - 1 / r)], [0, 1 / r, cy * (1 - 1 / r)], [0, 0, 1]])
        np.testing.assert_allclose(H, expected, atol=1e-9)
        # The centred patch of the source fills the target.
        margin = (1 - r) / 2
        patch = np.array([[margin * W_, margin * H_], [(1 - margin) * W_, (1 - margin) * H_]])
        np.testing.assert_allclose(transform_points_np(H, patch - 0.5), CORNERS[[0, 2]], atol=1e-9)

    def test_invert_gives_inverse(self):
        cfg = HomographyParams(invert=True)
        for seed in range(5):
            H = sample_homography(np.random.default_rng(seed), H_, W_)
            Hi = sample_homography(np.random.default_rng(seed), H_, W_, cfg)
            np.testing.assert_allclose(Hi @ H / (Hi @ H)[2, 2], np.eye(3), atol=1e-9)

    def test_deterministic_by_seed(self):
        a = sample_homography(np.random.default_rng(7), H_, W_)
        b = sample_homography(np.random.default_rng(7), H_, W_)
        c = sample_homography(np.random.default_rng(8), H_, W_)
        np.testing.assert_array_equal(a, b)
        assert not np.allclose(a, c)

    @pytest.mark.parametrize("truncated_normal", [False, True])
    def test_many_seeds_well_formed(self, truncated_normal):
        cfg = HomographyParams(truncated_normal=truncated_normal)
        norm = np.diag([1 / W_, 1 / H_, 1.0])
        for seed in range(300):
            H = sample_homography(np.random.default_rng(seed), H_, W_, cfg)
            assert H.dtype == np.float64 and H.shape == (3, 3)
            assert np.isfinite(H).all() and H[2, 2] == pytest.approx(1.0)
            assert np.linalg.cond(norm @ H @ np.linalg.inv(norm)) < 1e3
            patch = transform_points_np(np.linalg.inv(H), CORNERS)
            # Convex, not reflected: the same turning sense as the image corners.
            assert (np.sign(turns(patch)) == np.sign(turns(CORNERS))).all()
            # Orientation preserved at the patch: Jacobian det(H) / w^3 > 0.
            w = np.c_[patch, np.ones(4)] @ H[2]
            assert (np.linalg.det(H) / w**3 > 0).all()

    def test_without_artifacts_target_comes_from_inside_source(self):
        cfg = HomographyParams(allow_artifacts=False)
        for seed in range(200):
            H = sample_homography(np.random.default_rng(seed), H_, W_, cfg)
            patch = transform_points_np(np.linalg.inv(H), CORNERS)
            assert (patch >= -0.5 - 1e-6).all()
            assert (patch <= np.array([W_, H_]) - 0.5 + 1e-6).all()
        _, valid = warp_image(np.zeros((H_, W_)), H, (H_, W_))
        assert valid.all()

    def test_translation_stays_within_overflow(self):
        cfg = HomographyParams(perspective=0.0, scaling=0.0, rotation=0.0)
        lo = -cfg.translation_overflow * np.array([W_, H_]) - 0.5
        hi = (1 + cfg.translation_overflow) * np.array([W_, H_]) - 0.5
        for seed in range(200):
            H = sample_homography(np.random.default_rng(seed), H_, W_, cfg)
            np.testing.assert_allclose(np.diag(H)[:2], 1 / cfg.patch_ratio)
            patch = transform_points_np(np.linalg.inv(H), CORNERS)
            assert (patch >= lo - 1e-6).all() and (patch <= hi + 1e-6).all()

    def test_patch_area_within_scaling_bounds(self):
        # Rotation (in normalised coordinates) and translation keep the area; scaling sets it.
        cfg = HomographyParams(perspective=0.0)
        r, a = cfg.patch_ratio, cfg.scaling
        ratios = []
        for seed in range(200):
            H = sample_homography(np.random.default_rng(seed), H_, W_, cfg)
            ratios.append(area(transform_points_np(np.linalg.inv(H), CORNERS)) / (W_ * H_))
        ratios = np.array(ratios)
        assert (ratios >= (r * (1 - a)) ** 2 - 1e-9).all()
        assert (ratios <= (r * (1 + a)) ** 2 + 1e-9).all()
        assert ratios.min() < r**2 < ratios.max()

    def test_rotation_reaches_its_range(self):
        cfg = HomographyParams(perspective=0.0, scaling=0.0, translation=False)
        angles = []
        for seed in range(200):
            patch = sample_patch(np.random.default_rng(seed), cfg)
            edge = patch[3] - patch[0]  # top edge, normalised
            angles.append(math.atan2(edge[1], edge[0]))
        angles = np.abs(angles)
        assert angles.max() <= cfg.rotation + 1e-9 and angles.max() > 0.8 * cfg.rotation

    @pytest.mark.parametrize(
        "kwargs",
        [
            {"patch_ratio": 0.0},
            {"patch_ratio": 1.5},
            {"scaling": 1.0},
            {"perspective": 0.4},
            {"rotation": -1.0},
            {"n_scales": 0},
        ],
    )
    def test_invalid_config(self, kwargs):
        with pytest.raises(ValueError):
            HomographyParams(**kwargs)


class TestHomographyFromPoints:
    def test_maps_points_exactly(self):
        src = np.array([[0.0, 0.0], [0.0, 10.0], [12.0, 11.0], [9.0, -1.0]])
        dst = np.array([[1.0, 2.0], [0.5, 9.0], [14.0, 12.0], [10.0, 1.0]])
        H = homography_from_points(src, dst)
        np.testing.assert_allclose(transform_points_np(H, src), dst, atol=1e-9)
        cv = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
        np.testing.assert_allclose(H, cv, rtol=1e-4, atol=1e-5)


class TestPointsInside:
    def test_boundaries(self):
        pts = np.array(
            [[-0.5, 0.0], [-0.51, 0.0], [5.49, 3.49], [5.5, 0.0], [0.0, 3.5], [np.nan, 1.0]]
        )
        np.testing.assert_array_equal(
            points_inside(pts, (4, 6)), [True, False, True, False, False, False]
        )

    def test_margin(self):
        pts = np.array([[1.5, 1.5], [1.4, 2.0], [3.49, 1.5], [3.5, 1.5]])
        np.testing.assert_array_equal(
            points_inside(pts, (8, 6), margin=2.0), [True, False, True, False]
        )


def blob(shape: tuple[int, int], xy: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    return np.exp(-((xs - xy[0]) ** 2 + (ys - xy[1]) ** 2) / (2 * sigma**2)).astype(np.float32)


def centroid(image: np.ndarray) -> np.ndarray:
    weights = np.where(image > 0.3 * image.max(), image, 0.0)
    ys, xs = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    return np.array([(xs * weights).sum(), (ys * weights).sum()]) / weights.sum()


class TestWarpImage:
    def test_identity(self):
        image = np.random.default_rng(0).random((20, 30)).astype(np.float32)
        out, valid = warp_image(image, np.eye(3), (20, 30))
        np.testing.assert_allclose(out, image, atol=1e-6)
        assert out.dtype == np.float32 and valid.dtype == bool and valid.all()

    def test_translation_invalid_strip(self):
        h, w = 20, 30
        image = np.random.default_rng(0).random((h, w)).astype(np.float32)
        out, valid = warp_image(image, translation(3.0, -2.0), (h, w))
        expected = np.zeros((h, w), bool)
        expected[: h - 2, 3:] = True  # x_t < 3 and y_t >= h - 2 come from outside
        np.testing.assert_array_equal(valid, expected)
        np.testing.assert_allclose(out[: h - 2, 3:], image[2:, : w - 3], atol=1e-6)

    def test_other_output_shape(self):
        out, valid = warp_image(np.ones((10, 10)), translation(0.0, 0.0), (12, 8))
        assert out.shape == valid.shape == (12, 8)
        assert valid[:10].all() and not valid[10:].any()

    def test_dot_lands_on_warped_point(self):
        rng = np.random.default_rng(0)
        for seed in range(10):
            H = sample_homography(np.random.default_rng(seed), H_, W_)
            # A point well inside the target, mapped back to the source.
            target_xy = rng.uniform([40, 40], [W_ - 40, H_ - 40])
            source_xy = transform_points_np(np.linalg.inv(H), target_xy[None])[0]
            # No reflection: a blob near the source border would get a mirrored twin.
            out, valid = warp_image(blob((H_, W_), source_xy), H, (H_, W_), border_reflect=False)
            expected = transform_points_np(H, source_xy[None])[0]
            assert np.linalg.norm(centroid(out) - expected) < 1.0
            assert valid[round(expected[1]), round(expected[0])]

    @pytest.mark.parametrize("reflect", [True, False])
    def test_warp_pixels_is_warp_image_without_its_mask(self, reflect):
        image = np.random.default_rng(1).random((H_, W_)).astype(np.float32)
        H = sample_homography(np.random.default_rng(6), H_, W_)
        out = warp_pixels(image, H, (H_, W_), border_reflect=reflect)
        full, _ = warp_image(image, H, (H_, W_), border_reflect=reflect)
        np.testing.assert_array_equal(out, full)
        assert out.dtype == np.float32

    def test_valid_mask_matches_inverse_mapping(self):
        H = sample_homography(np.random.default_rng(5), H_, W_)
        _, valid = warp_image(np.zeros((H_, W_)), H, (H_, W_))
        ys, xs = np.mgrid[0:H_, 0:W_]
        back = transform_points_np(np.linalg.inv(H), np.c_[xs.ravel(), ys.ravel()])
        np.testing.assert_array_equal(valid.ravel(), points_inside(back, (H_, W_)))
        assert 0 < valid.mean() <= 1
