"""A registration pipeline in one file: registered on import, no other file knows it (used by
tests/test_evaluate.py to show that adding a pipeline needs nothing else)."""

from __future__ import annotations

import numpy as np

from xspec.methods.base import Features
from xspec.registration.interface import PIPELINES, Estimate
from xspec.registry import Settings


class IdentitySettings(Settings):
    scale: float = 1.0


@PIPELINES.register("identity", settings=IdentitySettings, needs_dense=False)
class Identity:
    """Predicts ``scale`` times the identity; matches each source keypoint to itself."""

    def __init__(self, settings: IdentitySettings) -> None:
        self.settings = settings

    def __call__(self, source: Features, target: Features, image_size: tuple[int, int]) -> Estimate:
        n = min(len(source), len(target))
        h = np.diag([self.settings.scale, self.settings.scale, 1.0])
        points = np.asarray(source.keypoints[:n], np.float64)
        return Estimate(h, "", points, points, np.ones(n, bool))
