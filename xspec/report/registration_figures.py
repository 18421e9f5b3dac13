"""Figures of one registration: the warped thermal image over the visible one, and the matches.

Images in are (H, W) float32 in [0, 1]; figures out are (H, W, 3) uint8 BGR, ready for
``cv2.imwrite``.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from xspec.data.homography import warp_image
from xspec.methods.base import to_uint8

GREEN, RED = (0, 200, 0), (0, 0, 255)
WHITE, BLACK = (255, 255, 255), (0, 0, 0)


class MatchSet(Protocol):
    """Matches to draw: ``src_points`` (M, 2), ``dst_points`` (M, 2), ``inliers`` (M,) bool."""

    src_points: np.ndarray
    dst_points: np.ndarray
    inliers: np.ndarray


def draw_overlay(visible: np.ndarray, thermal: np.ndarray, homography: np.ndarray) -> np.ndarray:
    """The thermal image warped by ``homography`` (thermal -> visible) over the visible image.

    Inside the warped thermal image's footprint, the thermal image is magenta and the visible
    image green (aligned structure that is bright in both turns white); elsewhere the visible
    image is grey.

    Args:
        visible: (H, W) target image.
        thermal: (h, w) source image.
        homography: (3, 3) thermal -> visible pixels.
    Returns:
        (H, W, 3) uint8 BGR.
    """
    warped, valid = warp_image(thermal, homography, visible.shape, border_reflect=False)
    v, t = to_uint8(visible), to_uint8(warped)
    magenta = np.where(valid, t, v)
    return np.stack([magenta, v, magenta], axis=-1)


def _spread(indices: np.ndarray, limit: int) -> np.ndarray:
    """At most ``limit`` of ``indices``, evenly spaced (deterministic)."""
    if len(indices) <= limit:
        return indices
    return indices[np.linspace(0, len(indices) - 1, limit).round().astype(int)]


def draw_matches(
    thermal: np.ndarray,
    visible: np.ndarray,
    matches: MatchSet,
    max_inliers: int = 400,
    max_outliers: int = 200,
) -> np.ndarray:
    """Thermal (left) and visible (right) side by side, matches as lines: inliers green,
    outliers red, at most ``max_inliers`` and ``max_outliers`` of them (evenly spread), with
    the counts written in the corner.

    Args:
        thermal: (h, w) source image.
        visible: (H, W) target image.
        matches: (M, 2) thermal and visible points, (M,) inlier flags.
    Returns:
        (max(h, H), w + W, 3) uint8 BGR.
    """
    (h, w), (hv, wv) = thermal.shape, visible.shape
    canvas = np.zeros((max(h, hv), w + wv), np.uint8)
    canvas[:h, :w], canvas[:hv, w:] = to_uint8(thermal), to_uint8(visible)
    canvas = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    src = np.asarray(matches.src_points, np.float64).reshape(-1, 2)
    dst = np.asarray(matches.dst_points, np.float64).reshape(-1, 2) + [w, 0]
    inliers = np.asarray(matches.inliers, bool).reshape(-1)
    drawn = (
        (_spread(np.flatnonzero(~inliers), max_outliers), RED),
        (_spread(np.flatnonzero(inliers), max_inliers), GREEN),
    )
    for indices, colour in drawn:
        for i in indices:
            if not (np.isfinite(src[i]).all() and np.isfinite(dst[i]).all()):
                continue
            p, q = tuple(np.rint(src[i]).astype(int)), tuple(np.rint(dst[i]).astype(int))
            cv2.line(canvas, p, q, colour, 1, cv2.LINE_AA)
            cv2.circle(canvas, p, 2, colour, -1, cv2.LINE_AA)
            cv2.circle(canvas, q, 2, colour, -1, cv2.LINE_AA)
    text = f"{int(inliers.sum())} inliers / {len(inliers)} matches"
    scale = max(0.4, min(canvas.shape[:2]) / 600)
    origin, thick = (5, int(20 * scale) + 5), max(1, round(scale))
    for colour, width in ((BLACK, thick + 2), (WHITE, thick)):  # outlined, readable anywhere
        cv2.putText(
            canvas, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, width, cv2.LINE_AA
        )
    return canvas
