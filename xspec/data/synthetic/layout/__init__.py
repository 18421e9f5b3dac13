"""Scene layout: the geometry of one top-down agricultural scene, rasterised into a Scene.

The elements are drawn in a fixed order, later ones covering earlier ones: fields, water, roads
and tracks, farmyards and buildings, trees. All randomness comes from one generator, so the
order of the draws is part of the dataset's definition.
"""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic.layout.buildings import farmyards
from xspec.data.synthetic.layout.fields import fields
from xspec.data.synthetic.layout.roads import roads
from xspec.data.synthetic.layout.scene import (
    LAYER_BUILDING,
    LAYER_GROUND,
    LAYER_TREE,
    LAYER_YARD,
    Parcels,
    Scene,
    parcel_arrays,
)
from xspec.data.synthetic.layout.trees import trees
from xspec.data.synthetic.layout.water import water
from xspec.data.synthetic.materials import FIELD_MATERIALS, MaterialId

__all__ = [
    "LAYER_BUILDING",
    "LAYER_GROUND",
    "LAYER_TREE",
    "LAYER_YARD",
    "Parcels",
    "Scene",
    "build_scene",
    "parcel_arrays",
]


def build_scene(rng: np.random.Generator, height: int, width: int) -> Scene:
    """A new random scene of (height, width) pixels."""
    scene = Scene.empty(height, width)
    scene.add_parcel(rng, MaterialId.SOIL)  # parcel 0: background, normally fully covered by fields
    grid_lines = fields(rng, scene, height, width)
    water(rng, scene, height, width)
    roads(rng, scene, grid_lines, height, width)
    farmyards(rng, scene, height, width)
    trees(rng, scene, grid_lines, height, width)
    # rows belong to the fields; roads, roofs and trees drawn later cover them
    field_like = np.isin(np.asarray(scene.material), [m for m, _ in FIELD_MATERIALS])
    scene.rows[~field_like[scene.parcel]] = 0.0
    return scene
