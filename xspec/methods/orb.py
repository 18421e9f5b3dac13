"""ORB (Rublee et al. 2011) from OpenCV, on the 8-bit image; binary descriptors."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import cv2
import numpy as np
from pydantic import Field, NonNegativeInt, PositiveInt

from xspec.errors import UserError
from xspec.methods.base import Features, check_image, cv2_error_text, empty_features, to_uint8
from xspec.methods.registry import METHODS
from xspec.registry import Settings

BYTES = 32


class OrbSettings(Settings):
    """``cv2.ORB_create`` arguments (OpenCV's defaults, but 2000 features)."""

    nfeatures: PositiveInt = 2000
    scaleFactor: Annotated[float, Field(gt=1.0)] = 1.2  # noqa: N815 (OpenCV's names)
    nlevels: PositiveInt = 8
    edgeThreshold: NonNegativeInt = 31  # noqa: N815
    firstLevel: NonNegativeInt = 0  # noqa: N815
    WTA_K: Literal[2, 3, 4] = 2  # noqa: N815
    scoreType: Literal[0, 1] = 0  # noqa: N815 (0 Harris, 1 FAST)
    patchSize: Annotated[int, Field(ge=2)] = 31  # noqa: N815
    fastThreshold: NonNegativeInt = 20  # noqa: N815


@METHODS.register("orb", settings=OrbSettings)
class Orb:
    """``cv2.ORB_create(nfeatures=2000, **options)``; descriptors (N, 32) uint8, Hamming."""

    name = "orb"

    def __init__(self, nfeatures: int = 2000, **options: Any) -> None:
        options = {"nfeatures": nfeatures, **options}
        try:
            self.detector = cv2.ORB_create(**options)
        except cv2.error as err:
            raise UserError(f"orb: bad options {options}: {cv2_error_text(err)}") from err
        self.options = options

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 32) uint8 descriptors, binary=True."""
        gray = to_uint8(check_image(image, self.name))
        keypoints, descriptors = self.detector.detectAndCompute(gray, None)
        if not keypoints or descriptors is None:
            return empty_features(BYTES, binary=True)
        return Features(
            keypoints=np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2),
            scores=np.array([k.response for k in keypoints], np.float32),
            descriptors=np.asarray(descriptors, np.uint8),
            binary=True,
        )
