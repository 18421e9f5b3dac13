"""Roads and dirt tracks."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic.layout.geometry import polyline, segment_intersections
from xspec.data.synthetic.layout.scene import LAYER_GROUND, Scene
from xspec.data.synthetic.materials import MaterialId


def roads(
    rng: np.random.Generator, scene: Scene, grid_lines: list[np.ndarray], height: int, width: int
) -> None:
    """An asphalt road crossing the image and dirt tracks along some field boundaries.

    ``grid_lines``: the field grid's node lines, each (K, 2) (x, y).
    """
    if rng.uniform() < 0.75:
        road = polyline(rng, height, width, int(rng.integers(1, 4)))
        pid = scene.add_parcel(rng, MaterialId.ASPHALT)
        thickness = int(rng.integers(7, 13))
        scene.stroke(np.round(road).astype(np.int32), pid, LAYER_GROUND, thickness)
        for x, y in road[1:-1]:
            scene.corners.append((x, y, LAYER_GROUND))
        for line in grid_lines:  # T and X junctions of the road with field boundaries
            for x, y in segment_intersections(road, line):
                scene.corners.append((x, y, LAYER_GROUND))
    n_tracks = int(rng.integers(1, 4))
    for k in rng.permutation(len(grid_lines))[:n_tracks]:
        line = grid_lines[k]
        pid = scene.add_parcel(rng, MaterialId.DIRT)
        thickness = int(rng.integers(3, 6))
        scene.stroke(np.round(line).astype(np.int32), pid, LAYER_GROUND, thickness)
