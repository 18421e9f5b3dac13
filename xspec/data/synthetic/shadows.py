"""Cast shadows of buildings, sheds and trees, shared by both renderers."""

from __future__ import annotations

import cv2
import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout import LAYER_BUILDING, Scene

_SIN_5_DEG = float(exact.sin(np.deg2rad(5.0)))


def shadow_mask(scene: Scene, sun: np.ndarray) -> np.ndarray:
    """Cast shadows (H, W) float32 in {0, 1} for sun direction (3,); empty if the sun is down."""
    mask = np.zeros(scene.parcel.shape, np.uint8)
    if sun[2] <= 0.0:
        return mask.astype(np.float32)
    # shadow geometry uses at least 5 degrees of elevation, so dusk shadows stay finite
    along = sun[:2] / max(float(sun[2]), _SIN_5_DEG)
    for poly, h in scene.polygons:
        hull = cv2.convexHull(np.round(np.concatenate([poly, poly - h * along])).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    for x, y, r, h in scene.discs:
        dx, dy = -h * along
        p0 = (int(round(x)), int(round(y)))
        cv2.line(mask, p0, (int(round(x + dx)), int(round(y + dy))), 1, max(int(round(2 * r)), 1))
    mask[scene.layer >= LAYER_BUILDING] = 0  # roofs and crowns are lit from above
    return mask.astype(np.float32)
