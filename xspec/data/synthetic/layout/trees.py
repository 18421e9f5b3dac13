"""Trees: isolated trees, small woods and hedges, as discs."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout.scene import LAYER_TREE, Scene
from xspec.data.synthetic.materials import MaterialId


def trees(
    rng: np.random.Generator, scene: Scene, grid_lines: list[np.ndarray], height: int, width: int
) -> None:
    """Isolated trees, small woods and hedges along field boundaries (``grid_lines``, each
    (K, 2) (x, y)), as discs; a tree is 2-3 times as tall as its crown's radius."""
    discs: list[tuple[float, float, float]] = []
    for _ in range(int(rng.integers(0, 15))):
        discs.append((rng.uniform(0, width), rng.uniform(0, height), rng.uniform(4, 10)))
    for _ in range(int(rng.choice([0, 0, 1, 2]))):
        centre = np.array([width, height]) * rng.uniform(0, 1, 2)
        spread = rng.uniform(20, 60)
        for _ in range(int(rng.integers(10, 40))):
            x, y = centre + rng.normal(0, spread, 2)
            discs.append((x, y, rng.uniform(5, 11)))
    for k in rng.permutation(len(grid_lines))[: int(rng.integers(0, 4))]:
        line = grid_lines[k]
        seg = int(rng.integers(0, len(line) - 1))
        a, b = line[seg], line[seg + 1]
        steps = max(int(exact.norm2(b - a) / 5), 2)
        for t in np.linspace(0.05, 0.95, steps):
            x, y = a + t * (b - a) + rng.normal(0, 1.0, 2)
            discs.append((x, y, rng.uniform(3, 5)))
    for x, y, r in discs:
        scene.disc(x, y, r, scene.add_parcel(rng, MaterialId.TREE), LAYER_TREE)
        scene.discs.append((x, y, r, rng.uniform(2.0, 3.0) * r))
