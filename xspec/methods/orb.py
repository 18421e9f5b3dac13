"""ORB (Rublee et al. 2011) from OpenCV, on the 8-bit image; binary descriptors."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from xspec.methods.base import Features, opencv_detector, opencv_features
from xspec.methods.registry import METHODS, OrbSettings

BYTES = 32


@METHODS.register("orb", settings=OrbSettings)
class Orb:
    """``cv2.ORB_create(nfeatures=2000, **options)``; descriptors (N, 32) uint8, Hamming."""

    name = "orb"

    def __init__(self, nfeatures: int = 2000, **options: Any) -> None:
        self.options = {"nfeatures": nfeatures, **options}
        self.detector = opencv_detector(cv2.ORB_create, self.options, self.name)

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 32) uint8 descriptors, binary=True."""
        return opencv_features(self.detector, image, self.name, BYTES, binary=True)
