"""Ponds and streams."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout.geometry import polyline
from xspec.data.synthetic.layout.scene import LAYER_GROUND, Scene
from xspec.data.synthetic.materials import MaterialId


def water(rng: np.random.Generator, scene: Scene, height: int, width: int) -> None:
    """Ponds (smooth blobs) and streams (meandering polylines); no corners."""
    if rng.uniform() < 0.45:
        centre = np.array([width, height]) * rng.uniform(0.1, 0.9, 2)
        angles = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        radius = rng.uniform(15, 50)
        harmonics = sum(
            rng.normal(0, 0.12) * exact.cos(k * angles + rng.uniform(0, 2 * np.pi))
            for k in (2, 3, 4)
        )
        r = radius * (1.0 + harmonics) * np.array([1.0, rng.uniform(0.5, 1.0)])[:, None]
        outline = (r * np.stack([exact.cos(angles), exact.sin(angles)])).T  # (40, 2)
        blob = centre + exact.rotate(outline, rng.uniform(0, np.pi))
        scene.fill(blob, scene.add_parcel(rng, MaterialId.WATER), LAYER_GROUND)
    if rng.uniform() < 0.3:
        line = polyline(rng, height, width, 0)
        t = np.linspace(0, 1, 60)[:, None]
        d = line[-1] - line[0]
        n = np.array([-d[1], d[0]]) / exact.norm2(d)
        meander = 18 * exact.sin(2 * np.pi * (t * rng.uniform(2, 5) + rng.uniform())) * n
        pts = np.round(line[0] + t * d + meander).astype(np.int32)
        thickness = int(rng.integers(3, 9))
        scene.stroke(pts, scene.add_parcel(rng, MaterialId.WATER), LAYER_GROUND, thickness)
