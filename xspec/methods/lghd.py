"""LGHD: the Log-Gabor Histogram Descriptor (Aguilera, Sappa, Toledo 2015) on FAST keypoints.

As in MultiPoint's Python baseline: a log-Gabor bank of 4 scales x 6 orientations (wavelengths
3 * 1.6^s) is applied once per image in the frequency domain; per pixel and scale, the index of
the orientation with the largest response amplitude is kept. A keypoint's descriptor is, per
scale, the 6-bin histogram of those indices in each cell of a 4 x 4 grid over the 40 x 40 patch
around it: 4 scales x 16 cells x 6 bins = 384 values. Each scale's 96 values are L2-normalised,
then the whole vector is divided by 2, so it has unit length overall.

The amplitude argmax ignores the image's mean (the filters have no DC response) and its scale,
so the descriptor is invariant to global brightness and contrast changes.

Borders: the image is reflect-padded before filtering, so :func:`lghd_descriptors` describes any
keypoint; the :class:`Lghd` method still drops FAST keypoints closer than ``border`` (default 20,
half a patch) pixels to the image border, as the original does, since their patches would be
partly mirrored.
"""

from __future__ import annotations

import cv2
import numpy as np

from xspec.errors import UserError
from xspec.methods.base import (
    Features,
    check_image,
    check_max_keypoints,
    cv2_error_text,
    empty_features,
    strongest,
    to_uint8,
)
from xspec.methods.registry import METHODS, LghdSettings

SCALES = 4
ORIENTATIONS = 6
MIN_WAVELENGTH = 3.0
MULT = 1.6  # wavelength ratio between successive scales
SIGMA_ON_F = 0.75  # radial bandwidth: sigma of the log-Gaussian over the centre frequency
D_THETA_ON_SIGMA = 1.3  # angular bandwidth: orientation spacing over the angular sigma (Kovesi)
PATCH = 40
GRID = 4  # cells per patch side
CELL = PATCH // GRID
DIM = SCALES * GRID * GRID * ORIENTATIONS
# Reflection padding: at least half a patch, and a few wavelengths of the coarsest filter so the
# FFT's wrap-around stays outside the image.
PAD = 32


def log_gabor_bank(height: int, width: int) -> np.ndarray:
    """Frequency-domain log-Gabor filters (Kovesi's phasecong construction), in FFT order.

    Each filter is a radial log-Gaussian around 1 / (3 * 1.6^s) cycles per pixel (zero at DC),
    times Kovesi's low-pass (cut-off 0.45, order 15), times an angular Gaussian around
    o * pi / 6; being one-sided in frequency, its response is complex (even + odd part).

    Returns:
        (SCALES, ORIENTATIONS, height, width) float64.
    """
    fx = np.fft.fftfreq(width)[None, :]
    fy = np.fft.fftfreq(height)[:, None]
    radius = np.hypot(fx, fy)
    radius[0, 0] = 1.0  # avoid log(0); DC is zeroed below
    theta = np.arctan2(-fy, fx)
    lowpass = 1.0 / (1.0 + (radius / 0.45) ** 30)

    wavelengths = MIN_WAVELENGTH * MULT ** np.arange(SCALES)
    log_ratio = np.log(radius[None] * wavelengths[:, None, None])  # log(radius / f0)
    radial = np.exp(-(log_ratio**2) / (2 * np.log(SIGMA_ON_F) ** 2)) * lowpass
    radial[:, 0, 0] = 0.0

    angles = np.arange(ORIENTATIONS) * np.pi / ORIENTATIONS
    dtheta = np.abs(np.angle(np.exp(1j * (theta[None] - angles[:, None, None]))))  # wrapped
    theta_sigma = np.pi / ORIENTATIONS / D_THETA_ON_SIGMA
    angular = np.exp(-(dtheta**2) / (2 * theta_sigma**2))
    return radial[:, None] * angular[None]


def orientation_maps(image: np.ndarray) -> np.ndarray:
    """Per pixel and scale, the orientation index with the largest log-Gabor amplitude.

    Args:
        image: (H, W) float.
    Returns:
        (SCALES, H + 2 PAD, W + 2 PAD) uint8 in [0, ORIENTATIONS), on the reflect-padded image.
    """
    padded = np.pad(np.asarray(image, np.float64), PAD, mode="reflect")
    spectrum = np.fft.fft2(padded)
    bank = log_gabor_bank(*padded.shape)
    maps = np.empty((SCALES, *padded.shape), np.uint8)
    for s in range(SCALES):  # one scale at a time keeps memory at 6 complex images
        amplitude = np.abs(np.fft.ifft2(spectrum[None] * bank[s], axes=(-2, -1)))
        maps[s] = amplitude.argmax(axis=0)
    return maps


def lghd_descriptors(image: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """LGHD descriptors of given keypoints.

    Args:
        image: (H, W) float in [0, 1].
        keypoints: (N, 2) (x, y) pixels, rounded to the nearest pixel and clipped to the image;
            the 40 x 40 patch spans round(x) - 20 ... round(x) + 19 (likewise in y).
    Returns:
        (N, 384) float32, unit L2 norm; layout [scale][cell row][cell col][orientation bin].
    """
    image = check_image(image, "lghd")
    keypoints = np.asarray(keypoints, np.float64).reshape(-1, 2)
    height, width = image.shape
    if len(keypoints) == 0:
        return np.zeros((0, DIM), np.float32)

    maps = orientation_maps(image)
    onehot = maps[:, None] == np.arange(ORIENTATIONS, dtype=np.uint8)[None, :, None, None]
    # Integral images: the count of each orientation in any box is four lookups.
    integral = np.zeros((SCALES, ORIENTATIONS, maps.shape[1] + 1, maps.shape[2] + 1), np.int32)
    integral[:, :, 1:, 1:] = onehot.cumsum(axis=2, dtype=np.int32).cumsum(axis=3, dtype=np.int32)

    x = np.clip(np.rint(keypoints[:, 0]).astype(np.int64), 0, width - 1)
    y = np.clip(np.rint(keypoints[:, 1]).astype(np.int64), 0, height - 1)
    offsets = np.arange(GRID) * CELL - PATCH // 2 + PAD
    c0 = x[:, None] + offsets  # (N, GRID) first padded column of each cell
    r0 = y[:, None] + offsets
    c1, r1 = c0 + CELL, r0 + CELL
    rows0, rows1 = r0[:, :, None], r1[:, :, None]
    cols0, cols1 = c0[:, None, :], c1[:, None, :]
    counts = (
        integral[:, :, rows1, cols1]
        - integral[:, :, rows0, cols1]
        - integral[:, :, rows1, cols0]
        + integral[:, :, rows0, cols0]
    )  # (SCALES, ORIENTATIONS, N, GRID, GRID)
    hist = counts.transpose(2, 0, 3, 4, 1).reshape(len(keypoints), SCALES, -1).astype(np.float64)
    hist /= np.maximum(np.linalg.norm(hist, axis=-1, keepdims=True), 1e-12)
    return (hist.reshape(len(keypoints), DIM) / np.sqrt(SCALES)).astype(np.float32)


@METHODS.register("lghd", settings=LghdSettings)
class Lghd:
    """FAST keypoints (OpenCV, with non-maximum suppression) described by LGHD.

    Args:
        threshold: FAST intensity threshold on the 8-bit image.
        max_keypoints: keep the strongest (by FAST response); None keeps all.
        border: drop keypoints closer than this to the image border (0 keeps all).
    """

    name = "lghd"

    def __init__(
        self, threshold: int = 10, max_keypoints: int | None = 2000, border: int = PATCH // 2
    ) -> None:
        self.max_keypoints = check_max_keypoints(max_keypoints, self.name)
        if not isinstance(border, int) or border < 0:
            raise UserError(f"lghd: border must be a non-negative integer, got {border!r}")
        self.border = border
        try:
            self.detector = cv2.FastFeatureDetector_create(
                threshold=threshold, nonmaxSuppression=True
            )
        except cv2.error as err:
            raise UserError(
                f"lghd: bad FAST threshold {threshold!r}: {cv2_error_text(err)}"
            ) from err

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 384) float32 descriptors."""
        image = check_image(image, self.name)
        height, width = image.shape
        detected = self.detector.detect(to_uint8(image), None)
        if not detected:
            return empty_features(DIM)
        points = np.array([k.pt for k in detected], np.float32).reshape(-1, 2)
        scores = np.array([k.response for k in detected], np.float32)
        b = self.border
        inside = (
            (points[:, 0] >= b)
            & (points[:, 0] <= width - 1 - b)
            & (points[:, 1] >= b)
            & (points[:, 1] <= height - 1 - b)
        )
        points, scores = points[inside], scores[inside]
        keep = strongest(scores, self.max_keypoints)
        points, scores = points[keep], scores[keep]
        if len(points) == 0:
            return empty_features(DIM)
        return Features(points, scores, lghd_descriptors(image, points))
