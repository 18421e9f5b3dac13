"""Photometric augmentation of training images, as MultiPoint (after SuperPoint) does it.

Images are (H, W) float32 in [0, 1]. Each operation is a pure function of the image and a
``numpy.random.Generator``; :func:`photometric_augment` applies the enabled ones in a random
order and clips to [0, 1] after each, as MultiPoint does, so the result is in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from xspec.params import PhotometricParams


def _clip(image: np.ndarray) -> np.ndarray:
    return np.clip(image, 0.0, 1.0).astype(np.float32, copy=False)


def random_brightness(image: np.ndarray, rng: np.random.Generator, amplitude: float) -> np.ndarray:
    """Add one value drawn uniformly in [-amplitude, amplitude] to every pixel; (H, W) -> (H, W)."""
    return _clip(image + np.float32(rng.uniform(-amplitude, amplitude)))


def random_contrast(
    image: np.ndarray, rng: np.random.Generator, strength: tuple[float, float]
) -> np.ndarray:
    """Scale the deviations from the image mean by a factor uniform in ``strength``."""
    mean = image.mean()
    return _clip((image - mean) * np.float32(rng.uniform(*strength)) + mean)


def gaussian_noise(image: np.ndarray, rng: np.random.Generator, max_std: float) -> np.ndarray:
    """Add Gaussian noise whose standard deviation is uniform in [0, max_std]."""
    std = np.float32(rng.uniform(0.0, max_std))
    return _clip(image + std * rng.standard_normal(image.shape, dtype=np.float32))


def speckle_noise(image: np.ndarray, rng: np.random.Generator, max_prob: float) -> np.ndarray:
    """Set pixels to 0 with probability p and to 1 with probability p, p in [0, max_prob]."""
    prob = rng.uniform(0.0, max_prob)
    sample = rng.random(image.shape)
    out = image.copy()
    out[sample < prob] = 0.0
    out[sample > 1.0 - prob] = 1.0
    return out


def additive_shade(
    image: np.ndarray,
    rng: np.random.Generator,
    max_ellipses: int,
    transparency: tuple[float, float],
    kernel: tuple[int, int],
) -> np.ndarray:
    """Darken (or brighten) the image under a blurred mask of random filled ellipses.

    SuperPoint's ``additive_shade``: ellipses with semi-axes in [d / 5, d], d = min(H, W) / 4,
    are filled into a mask, which is blurred by a Gaussian of kernel size in ``kernel``; the
    image becomes ``image * (1 - t * mask)``, t uniform in ``transparency`` (t > 0 darkens).
    """
    h, w = image.shape
    min_dim = min(h, w) / 4
    mask = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(1, max_ellipses + 1))):
        ax = int(max(rng.random() * min_dim, min_dim / 5))
        ay = int(max(rng.random() * min_dim, min_dim / 5))
        rad = max(ax, ay)
        x = int(rng.integers(rad, w - rad)) if w - rad > rad else w // 2
        y = int(rng.integers(rad, h - rad)) if h - rad > rad else h // 2
        angle = rng.random() * 90.0
        cv2.ellipse(mask, (x, y), (ax, ay), angle, 0, 360, 1.0, -1)
    t = np.float32(rng.uniform(*transparency))
    size = int(rng.integers(kernel[0], kernel[1])) if kernel[1] > kernel[0] else kernel[0]
    size += 1 - size % 2  # odd
    mask = cv2.GaussianBlur(mask, (size, size), 0)
    return _clip(image * (1.0 - t * mask))


def motion_blur(image: np.ndarray, rng: np.random.Generator, max_kernel: int) -> np.ndarray:
    """Blur along a random direction (horizontal, vertical or a diagonal).

    The kernel size is odd, drawn in {1, 3, ..., max_kernel}; the line kernel is weighted by a
    Gaussian of variance size^2 / 16 and normalised, so constant images stay constant.
    """
    size = int(rng.integers(0, (max_kernel + 1) // 2)) * 2 + 1
    mode = rng.integers(4)
    centre = size // 2
    if mode == 0:
        kernel = np.zeros((size, size))
        kernel[centre, :] = 1.0
    elif mode == 1:
        kernel = np.zeros((size, size))
        kernel[:, centre] = 1.0
    elif mode == 2:
        kernel = np.eye(size)
    else:
        kernel = np.flipud(np.eye(size))
    grid = np.arange(size)[:, None] - centre
    kernel *= np.exp(-(grid**2 + grid.T**2) / (2.0 * size * size / 16.0))
    kernel /= kernel.sum()
    return _clip(cv2.filter2D(image, -1, kernel.astype(np.float32)))


_Op = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def _ops(config: PhotometricParams) -> list[_Op]:
    """The operations the config enables, in a fixed order (shuffled per image)."""
    ops: list[_Op] = []
    if config.brightness > 0:
        ops.append(lambda im, rng: random_brightness(im, rng, config.brightness))
    if config.contrast != (1.0, 1.0):
        ops.append(lambda im, rng: random_contrast(im, rng, config.contrast))
    if config.noise_std > 0:
        ops.append(lambda im, rng: gaussian_noise(im, rng, config.noise_std))
    if config.speckle > 0:
        ops.append(lambda im, rng: speckle_noise(im, rng, config.speckle))
    if config.shading_ellipses > 0:
        ops.append(
            lambda im, rng: additive_shade(
                im,
                rng,
                config.shading_ellipses,
                config.shading_transparency,
                config.shading_kernel,
            )
        )
    if config.motion_blur >= 3:
        ops.append(lambda im, rng: motion_blur(im, rng, config.motion_blur))
    return ops


def photometric_augment(
    image: np.ndarray, rng: np.random.Generator, config: PhotometricParams
) -> np.ndarray:
    """Apply the enabled photometric operations in a random order.

    Args:
        image: (H, W) float image in [0, 1]; not modified.
        rng: the source of all random draws (the order and every operation's parameters).
        config: which operations, and their ranges.

    Returns:
        (H, W) float32 in [0, 1]; the input itself if ``config.enabled`` is False.
    """
    if not config.enabled:
        return image
    out = np.asarray(image, dtype=np.float32)
    ops = _ops(config)
    for i in rng.permutation(len(ops)):
        out = ops[i](out, rng)
    return out
