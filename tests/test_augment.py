from __future__ import annotations

import numpy as np
import pytest

from xspec.data.augment import (
    additive_shade,
    gaussian_noise,
    motion_blur,
    photometric_augment,
    random_brightness,
    random_contrast,
    speckle_noise,
)
from xspec.params import PhotometricParams

# Every operation off; tests switch one on at a time.
OFF = PhotometricParams(
    brightness=0.0,
    contrast=(1.0, 1.0),
    noise_std=0.0,
    speckle=0.0,
    shading_ellipses=0,
    motion_blur=0,
)


def image(seed: int = 0, shape: tuple[int, int] = (48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).random(shape).astype(np.float32)


def only(**kwargs) -> PhotometricParams:
    return PhotometricParams(**{**OFF.model_dump(), **kwargs})


class TestPhotometricAugment:
    def test_range_shape_dtype(self):
        for seed in range(20):
            img = image(seed)
            out = photometric_augment(img, np.random.default_rng(seed), PhotometricParams())
            assert out.shape == img.shape and out.dtype == np.float32
            assert out.min() >= 0.0 and out.max() <= 1.0

    def test_deterministic_by_seed(self):
        img, cfg = image(), PhotometricParams()
        a = photometric_augment(img, np.random.default_rng(3), cfg)
        b = photometric_augment(img, np.random.default_rng(3), cfg)
        c = photometric_augment(img, np.random.default_rng(4), cfg)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)

    def test_input_not_modified(self):
        img = image()
        copy = img.copy()
        photometric_augment(img, np.random.default_rng(0), PhotometricParams(speckle=0.5))
        np.testing.assert_array_equal(img, copy)

    def test_disabled_returns_image(self):
        img = image()
        out = photometric_augment(img, np.random.default_rng(0), PhotometricParams(enabled=False))
        np.testing.assert_array_equal(out, img)

    def test_all_off_is_identity(self):
        img = image()
        np.testing.assert_array_equal(photometric_augment(img, np.random.default_rng(0), OFF), img)

    def test_order_is_random(self):
        # Brightness then contrast differs from contrast then brightness; both orders occur.
        img = np.linspace(0.3, 0.7, 100, dtype=np.float32).reshape(10, 10)
        cfg = only(brightness=0.15, contrast=(0.3, 1.8))
        orders = set()
        for seed in range(30):
            out = photometric_augment(img, np.random.default_rng(seed), cfg)
            # Replay the draws: the order first, then each operation's parameter.
            rng = np.random.default_rng(seed)
            first = rng.permutation(2)[0]
            orders.add(int(first))
            ops = [
                lambda x, r: random_brightness(x, r, 0.15),
                lambda x, r: random_contrast(x, r, (0.3, 1.8)),
            ]
            expected = img
            for i in (first, 1 - first):
                expected = ops[i](expected, rng)
            np.testing.assert_allclose(out, expected, atol=1e-6)
        assert orders == {0, 1}

    @pytest.mark.parametrize("kwargs", [{"brightness": -0.1}, {"contrast": (1.5, 1.0)}])
    def test_invalid_config(self, kwargs):
        with pytest.raises(ValueError):
            PhotometricParams(**kwargs)


class TestBrightness:
    def test_shifts_by_drawn_amount(self):
        img = np.full((8, 8), 0.5, np.float32)
        out = random_brightness(img, np.random.default_rng(1), 0.15)
        delta = np.random.default_rng(1).uniform(-0.15, 0.15)
        np.testing.assert_allclose(out, 0.5 + delta, atol=1e-6)

    def test_only_brightness_shifts_uniformly(self):
        img = np.random.default_rng(0).uniform(0.3, 0.7, (16, 16)).astype(np.float32)
        for seed in range(10):
            out = photometric_augment(img, np.random.default_rng(seed), only(brightness=0.15))
            shift = out - img
            np.testing.assert_allclose(shift, shift.mean(), atol=1e-6)
            assert abs(shift.mean()) <= 0.15

    def test_clipped(self):
        out = random_brightness(np.ones((4, 4), np.float32), np.random.default_rng(0), 5.0)
        assert out.min() >= 0 and out.max() <= 1


class TestContrast:
    def test_scales_deviation_from_mean(self):
        img = np.random.default_rng(0).uniform(0.45, 0.55, (16, 16)).astype(np.float32)
        out = random_contrast(img, np.random.default_rng(2), (0.3, 1.8))
        factor = np.random.default_rng(2).uniform(0.3, 1.8)
        np.testing.assert_allclose(out, (img - img.mean()) * factor + img.mean(), atol=1e-6)
        assert out.mean() == pytest.approx(img.mean(), abs=1e-6)


class TestGaussianNoise:
    def test_noise_std_bounded(self):
        img = np.full((200, 200), 0.5, np.float32)
        for seed in range(5):
            out = gaussian_noise(img, np.random.default_rng(seed), 0.06)
            std = np.random.default_rng(seed).uniform(0, 0.06)
            assert (out - img).std() == pytest.approx(std, rel=0.05, abs=1e-4)
            assert abs((out - img).mean()) < 0.01


class TestSpeckle:
    def test_sets_pixels_to_zero_or_one(self):
        img = np.full((100, 100), 0.5, np.float32)
        out = speckle_noise(img, np.random.default_rng(0), 0.2)
        changed = out != img
        assert changed.any()
        assert set(np.unique(out[changed])) <= {0.0, 1.0}
        prob = np.random.default_rng(0).uniform(0, 0.2)
        assert changed.mean() == pytest.approx(2 * prob, abs=0.02)


class TestShade:
    def test_positive_transparency_darkens(self):
        img = np.full((64, 80), 0.5, np.float32)
        out = additive_shade(img, np.random.default_rng(0), 20, (0.5, 0.5), (21, 31))
        assert (out <= img + 1e-6).all() and (out < img - 0.01).any()
        assert out.min() >= 0.5 * (1 - 0.5) - 1e-6  # the mask is at most 1

    def test_negative_transparency_brightens(self):
        img = np.full((64, 80), 0.5, np.float32)
        out = additive_shade(img, np.random.default_rng(0), 20, (-0.5, -0.5), (21, 31))
        assert (out >= img - 1e-6).all() and (out > img + 0.01).any()

    def test_small_image(self):
        out = additive_shade(image(0, (8, 8)), np.random.default_rng(0), 5, (-0.5, 0.8), (50, 100))
        assert out.shape == (8, 8) and out.min() >= 0 and out.max() <= 1


class TestMotionBlur:
    def test_constant_unchanged(self):
        img = np.full((16, 16), 0.4, np.float32)
        for seed in range(5):
            np.testing.assert_allclose(motion_blur(img, np.random.default_rng(seed), 3), img)

    def test_dot_spreads_along_a_line(self):
        img = np.zeros((15, 15), np.float32)
        img[7, 7] = 1.0
        sizes = set()
        for seed in range(20):
            out = motion_blur(img, np.random.default_rng(seed), 3)
            assert out.sum() == pytest.approx(1.0, abs=1e-5)
            ys, xs = np.nonzero(out > 1e-6)
            assert len(ys) in (1, 3)  # kernel 1 or 3, a line through the dot
            assert (np.abs(ys - 7) <= 1).all() and (np.abs(xs - 7) <= 1).all()
            sizes.add(len(ys))
        assert sizes == {1, 3}
