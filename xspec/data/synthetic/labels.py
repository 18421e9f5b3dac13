"""Labels: the corners of the scene geometry that show in both spectra."""

from __future__ import annotations

import cv2
import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout import Scene

# Minimum of the structure tensor's smaller eigenvalue (images in [0, 1]) for a corner to count.
MIN_STRUCTURE_OPTICAL = 1e-4
MIN_STRUCTURE_THERMAL = 6e-5

# The peak structure within PEAK_RADIUS px counts: labels may sit a pixel off the rendered corner.
PEAK_RADIUS = 2
STRUCTURE_SIGMA = 1.2  # px, smoothing first, so pixel noise of dark images is no structure
STRUCTURE_BLOCK = 7  # px, window of the structure tensor


def structure(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Two-dimensional structure (N,) float32 of ``image`` (H, W) float32 at (rows, cols): the
    largest, within PEAK_RADIUS px, of the smaller eigenvalue of the structure tensor of the
    slightly smoothed image (the image extended by reflection at its borders).

    Computed on a window around each point only (the same values as filtering the whole
    extended image), with :mod:`~xspec.data.synthetic.exact`'s filters, so the same on every
    CPU.
    """
    kernel = exact.gaussian_kernel(STRUCTURE_SIGMA)
    radius = PEAK_RADIUS + STRUCTURE_BLOCK // 2 + 1 + len(kernel) // 2
    if len(rows) == 0:
        return np.zeros(0, np.float32)
    windows = exact.patches(image, rows, cols, radius)  # (N, 2 radius + 1, 2 radius + 1)
    smooth = exact.correlate_valid(exact.correlate_valid(windows, kernel, -1), kernel, -2)
    eig = exact.min_eigenvalue_valid(smooth, STRUCTURE_BLOCK)  # (N, 2 PEAK + 1, 2 PEAK + 1)
    return eig.max(axis=(1, 2))


def select_keypoints(
    scene: Scene, optical: np.ndarray, thermal: np.ndarray, margin: int = 8
) -> np.ndarray:
    """Candidate corners inside the margin, unoccluded, and corner-like in both spectra.

    ``optical``, ``thermal``: (H, W) float32. Returns (N, 2) int64 (row, col).
    """
    h, w = optical.shape
    if not scene.corners:
        return np.zeros((0, 2), np.int64)
    cand = np.asarray(scene.corners, np.float64)
    cols = np.round(cand[:, 0]).astype(np.int64)
    rows = np.round(cand[:, 1]).astype(np.int64)
    layer = cand[:, 2]
    inside = (cols >= margin) & (cols < w - margin) & (rows >= margin) & (rows < h - margin)
    cols, rows, layer = cols[inside], rows[inside], layer[inside]
    cover = cv2.dilate(scene.layer, np.ones((3, 3), np.uint8))[rows, cols]
    rows, cols = rows[cover <= layer], cols[cover <= layer]
    s_opt, s_thr = structure(optical, rows, cols), structure(thermal, rows, cols)
    keep = (s_opt > MIN_STRUCTURE_OPTICAL) & (s_thr > MIN_STRUCTURE_THERMAL)
    points = np.stack([rows[keep], cols[keep]], axis=1)
    return dedupe(points, 4)


def dedupe(points: np.ndarray, radius: int) -> np.ndarray:
    """Drop points within ``radius`` px (Chebyshev) of an earlier one; (N, 2) -> (M, 2) int64."""
    if len(points) == 0:
        return points.astype(np.int64).reshape(0, 2)
    d = np.abs(points[:, None, :] - points[None, :, :]).max(-1)
    earlier = np.tril(d <= radius, k=-1).any(1)
    return points[~earlier].astype(np.int64)
