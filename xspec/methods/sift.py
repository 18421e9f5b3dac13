"""SIFT (Lowe 2004) from OpenCV, on the 8-bit image."""

from __future__ import annotations

from typing import Annotated, Any

import cv2
import numpy as np
from pydantic import Field, NonNegativeInt, PositiveInt

from xspec.errors import UserError
from xspec.methods.base import Features, check_image, cv2_error_text, empty_features, to_uint8
from xspec.methods.registry import METHODS
from xspec.registry import Settings

DIM = 128


class SiftSettings(Settings):
    """``cv2.SIFT_create`` arguments (OpenCV's defaults)."""

    nfeatures: NonNegativeInt = 0
    nOctaveLayers: PositiveInt = 3  # noqa: N815 (OpenCV's names)
    contrastThreshold: Annotated[float, Field(ge=0.0)] = 0.04  # noqa: N815
    edgeThreshold: Annotated[float, Field(gt=0.0)] = 10.0  # noqa: N815
    sigma: Annotated[float, Field(gt=0.0)] = 1.6


@METHODS.register("sift", settings=SiftSettings)
class Sift:
    """``cv2.SIFT_create(**options)``; scores are the keypoint responses, descriptors (N, 128)."""

    name = "sift"

    def __init__(self, **options: Any) -> None:
        try:
            self.detector = cv2.SIFT_create(**options)
        except cv2.error as err:
            raise UserError(f"sift: bad options {options}: {cv2_error_text(err)}") from err
        self.options = options

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 128) float32 descriptors."""
        gray = to_uint8(check_image(image, self.name))
        keypoints, descriptors = self.detector.detectAndCompute(gray, None)
        if not keypoints:
            return empty_features(DIM)
        return Features(
            keypoints=np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2),
            scores=np.array([k.response for k in keypoints], np.float32),
            descriptors=np.asarray(descriptors, np.float32),
        )
