"""SIFT (Lowe 2004) from OpenCV, on the 8-bit image."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from xspec.methods.base import Features, opencv_detector, opencv_features
from xspec.methods.registry import METHODS, SiftSettings

DIM = 128


@METHODS.register("sift", settings=SiftSettings)
class Sift:
    """``cv2.SIFT_create(**options)``; scores are the keypoint responses, descriptors (N, 128)."""

    name = "sift"

    def __init__(self, **options: Any) -> None:
        self.options = options
        self.detector = opencv_detector(cv2.SIFT_create, options, self.name)

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 128) float32 descriptors."""
        return opencv_features(self.detector, image, self.name, DIM)
