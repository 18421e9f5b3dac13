"""Labels: the corners of the scene geometry that show in both spectra."""

from __future__ import annotations

import cv2
import numpy as np

from xspec.data.synthetic.layout import Scene

# Minimum of the structure tensor's smaller eigenvalue (images in [0, 1]) for a corner to count.
MIN_STRUCTURE_OPTICAL = 1e-4
MIN_STRUCTURE_THERMAL = 6e-5


def structure(image: np.ndarray) -> np.ndarray:
    """Two-dimensional structure (H, W) float32 of ``image`` (H, W) float32: min eigenvalue of
    the structure tensor of the slightly smoothed image (so pixel noise of dark images does not
    count as structure)."""
    return cv2.cornerMinEigenVal(cv2.GaussianBlur(image, (0, 0), 1.2), blockSize=7, ksize=3)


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
    keep = cover <= layer
    # the peak structure within 2 px: labels may sit a pixel off the rendered corner
    kernel = np.ones((5, 5), np.uint8)
    s_opt = cv2.dilate(structure(optical), kernel)[rows, cols]
    s_thr = cv2.dilate(structure(thermal), kernel)[rows, cols]
    keep &= (s_opt > MIN_STRUCTURE_OPTICAL) & (s_thr > MIN_STRUCTURE_THERMAL)
    points = np.stack([rows[keep], cols[keep]], axis=1)
    return dedupe(points, 4)


def dedupe(points: np.ndarray, radius: int) -> np.ndarray:
    """Drop points within ``radius`` px (Chebyshev) of an earlier one; (N, 2) -> (M, 2) int64."""
    if len(points) == 0:
        return points.astype(np.int64).reshape(0, 2)
    d = np.abs(points[:, None, :] - points[None, :, :]).max(-1)
    earlier = np.tril(d <= radius, k=-1).any(1)
    return points[~earlier].astype(np.int64)
