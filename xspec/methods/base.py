"""The feature-method interface: an image in, :class:`Features` out.

Images are (H, W) float32 in [0, 1]; keypoints are (x, y) pixels with integer coordinates at pixel
centres (see ``xspec.model.network``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
import torch

from xspec.errors import UserError
from xspec.evaluation.metrics import nms_peaks


class MethodNotRun(UserError):
    """A method that cannot run here (e.g. SuperPoint without its weights); the message says why."""


@dataclass
class Features:
    """Detections and descriptions of one image.

    Attributes:
        keypoints: (N, 2) float32 (x, y) pixels.
        scores: (N,) float32 detector responses, larger is stronger.
        descriptors: (N, D) float32, or (N, 32) uint8 packed bits for binary methods (ORB).
        binary: True if descriptors are matched with the Hamming distance.
        dense: learned methods only: {"logits": (1, 65, H/8, W/8), "descriptors": (1, D, H/8,
            W/8)}, the raw network outputs for the differentiable and weighted pipelines.
    """

    keypoints: np.ndarray
    scores: np.ndarray
    descriptors: np.ndarray
    binary: bool = False
    dense: dict[str, torch.Tensor] | None = None

    def __len__(self) -> int:
        return len(self.keypoints)


class FeatureMethod(Protocol):
    """Turns an (H, W) float32 image in [0, 1] into :class:`Features`."""

    name: str

    def __call__(self, image: np.ndarray) -> Features: ...


def check_image(image: np.ndarray, method: str) -> np.ndarray:
    """The image as a contiguous (H, W) float32 array; UserError naming ``method`` otherwise."""
    image = np.asarray(image)
    if image.ndim != 2 or image.size == 0:
        raise UserError(f"{method}: expected a 2-D (H, W) image, got shape {image.shape}")
    if not np.issubdtype(image.dtype, np.floating):
        raise UserError(f"{method}: expected a float image in [0, 1], got dtype {image.dtype}")
    return np.ascontiguousarray(image, dtype=np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1] -> (H, W) uint8, rounded, values outside [0, 1] clipped."""
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)


def strongest(scores: np.ndarray, max_keypoints: int | None) -> np.ndarray:
    """Indices of the ``max_keypoints`` largest scores (all if None), strongest first: (K,)."""
    order = np.argsort(-scores, kind="stable")
    return order if max_keypoints is None else order[:max_keypoints]


def empty_features(dim: int, binary: bool = False) -> Features:
    """No detections: (0, 2) keypoints, (0,) scores, (0, dim) descriptors."""
    dtype = np.uint8 if binary else np.float32
    return Features(
        keypoints=np.zeros((0, 2), np.float32),
        scores=np.zeros(0, np.float32),
        descriptors=np.zeros((0, dim), dtype),
        binary=binary,
    )


def check_max_keypoints(value: int | None, method: str) -> int | None:
    """``value`` if None or a positive int; UserError naming ``method`` otherwise."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise UserError(
            f"{method}: max_keypoints must be a positive integer or None, got {value!r}"
        )
    return value


def cv2_error_text(err: Exception) -> str:
    """An OpenCV error message on one line (cv2.error messages span several)."""
    lines = [line.strip(" >-") for line in str(err).splitlines()]
    return "; ".join(line for line in lines if line)


def heatmap_keypoints(
    heatmap: torch.Tensor,
    threshold: float,
    nms_radius: int,
    border: int = 0,
    max_keypoints: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Discrete keypoints of a heatmap: NMS peaks at or above ``threshold``, strongest first.

    Args:
        heatmap: (H, W) keypoint probabilities.
        threshold: minimum heatmap value of a keypoint.
        nms_radius: a peak is the maximum of its (2r+1)^2 window.
        border: peaks closer than this to the image border are dropped.
        max_keypoints: keep the strongest; None keeps all.
    Returns:
        points (N, 2) float32 (x, y) pixels, scores (N,) float32 heatmap values.
    """
    heatmap = heatmap.float()
    peaks = nms_peaks(heatmap[None], nms_radius)[0] & (heatmap >= threshold)
    if border > 0:
        peaks[:border] = peaks[-border:] = False
        peaks[:, :border] = peaks[:, -border:] = False
    rows, cols = torch.nonzero(peaks, as_tuple=True)
    scores = heatmap[rows, cols]
    order = torch.argsort(scores, descending=True, stable=True)
    if max_keypoints is not None:
        order = order[:max_keypoints]
    points = torch.stack([cols[order], rows[order]], dim=-1).float()
    return points, scores[order]


def check_detection(threshold: float, nms_radius: int, border: int, method: str) -> None:
    """UserError naming ``method`` unless threshold >= 0 and nms_radius, border are ints >= 0."""
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or threshold < 0:
        raise UserError(f"{method}: threshold must be a number >= 0, got {threshold!r}")
    for key, value in (("nms_radius", nms_radius), ("border", border)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise UserError(f"{method}: {key} must be an integer >= 0, got {value!r}")


def opencv_detector(create: Callable[..., Any], options: dict[str, Any], method: str) -> Any:
    """``create(**options)`` (e.g. ``cv2.SIFT_create``); UserError naming ``method`` if OpenCV
    rejects the options."""
    try:
        return create(**options)
    except cv2.error as err:
        raise UserError(f"{method}: bad options {options}: {cv2_error_text(err)}") from err


def opencv_features(
    detector: Any, image: np.ndarray, method: str, dim: int, binary: bool = False
) -> Features:
    """``detector.detectAndCompute`` on the 8-bit image: (N, 2) keypoints ``k.pt``, scores the
    responses, (N, dim) descriptors (float32, or uint8 packed bits when ``binary``)."""
    gray = to_uint8(check_image(image, method))
    keypoints, descriptors = detector.detectAndCompute(gray, None)
    if not keypoints or descriptors is None:
        return empty_features(dim, binary)
    return Features(
        keypoints=cv2.KeyPoint_convert(keypoints).astype(np.float32).reshape(-1, 2),
        scores=np.array([k.response for k in keypoints], np.float32),
        descriptors=np.asarray(descriptors, np.uint8 if binary else np.float32),
        binary=binary,
    )
