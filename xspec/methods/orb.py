"""ORB (Rublee et al. 2011) from OpenCV, on the 8-bit image; binary descriptors."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import cv2
import numpy as np
from pydantic import Field, NonNegativeInt, PositiveInt

from xspec.methods.base import Features, opencv_detector, opencv_features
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
        self.options = {"nfeatures": nfeatures, **options}
        self.detector = opencv_detector(cv2.ORB_create, self.options, self.name)

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 32) uint8 descriptors, binary=True."""
        return opencv_features(self.detector, image, self.name, BYTES, binary=True)
