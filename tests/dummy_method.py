"""A feature method in one file: registered on import, no other file knows it (used by
tests/test_evaluate.py to show that adding a method needs nothing else)."""

from __future__ import annotations

import numpy as np

from xspec.methods.base import Features, check_image
from xspec.methods.registry import METHODS
from xspec.registry import Settings


class GridSettings(Settings):
    step: int = 16


@METHODS.register("grid", settings=GridSettings)
class Grid:
    """Keypoints on a regular grid, described by the 3x3 patch around them."""

    name = "grid"

    def __init__(self, step: int = 16) -> None:
        self.step = step

    def __call__(self, image: np.ndarray) -> Features:
        image = check_image(image, self.name)
        h, w = image.shape
        ys, xs = np.mgrid[self.step // 2 : h - 1 : self.step, self.step // 2 : w - 1 : self.step]
        points = np.stack([xs.ravel(), ys.ravel()], -1).astype(np.float32)
        patches = np.stack(
            [image[ys.ravel() + dy, xs.ravel() + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)],
            -1,
        )
        return Features(points, np.ones(len(points), np.float32), patches.astype(np.float32))
