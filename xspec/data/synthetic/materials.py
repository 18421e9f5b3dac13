"""The surface materials of the synthetic scenes: one record per material, one table of them.

Each :class:`Material` holds everything both renderers need to know about a surface. Vectorised
code indexes per-material numpy arrays by material id; :func:`material_arrays` derives them from
:data:`MATERIALS`, so the table is the only place a material's properties are written down.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

import numpy as np


class MaterialId(IntEnum):
    """Index of a material in :data:`MATERIALS` and in every array of :func:`material_arrays`."""

    SOIL = 0
    CROP_GREEN = 1
    CROP_DRY = 2
    GRASS = 3
    ASPHALT = 4
    DIRT = 5
    ROOF_TILE = 6
    ROOF_METAL = 7
    TREE = 8
    WATER = 9
    CONCRETE = 10


@dataclass(frozen=True)
class Material:
    """Visible and thermal properties of one surface material.

    Attributes:
        id: the material's index.
        albedo: (low, high) range of the visible albedo; each parcel draws its own from it.
        texture: relative albedo variation (fine, medium, coarse); fine is visible only, medium
            and coarse stand for moisture and canopy density and reach the thermal image too.
        heating: solar heating amplitude A [K at full sun].
        night_offset: night-time temperature offset N [K] (water and asphalt warm at night).
        lag_h: thermal lag [h] of the solar load (water and asphalt store heat).
        moisture_coupling: sign and strength of the link between relative albedo and
            temperature (moisture, canopy); negative for paved and roofed surfaces.
        emissivity: long-wave emissivity; the rest of the apparent temperature is reflected sky.
    """

    id: MaterialId
    albedo: tuple[float, float]
    texture: tuple[float, float, float]
    heating: float
    night_offset: float
    lag_h: float
    moisture_coupling: float
    emissivity: float


_M = MaterialId
# id, albedo range, texture (fine, medium, coarse), heating A [K], night offset N [K], lag [h],
# moisture coupling, emissivity
MATERIALS: tuple[Material, ...] = (
    Material(_M.SOIL, (0.18, 0.34), (0.06, 0.19, 0.10), 22.0, -2.0, 1.0, 1.0, 0.93),
    Material(_M.CROP_GREEN, (0.09, 0.18), (0.07, 0.16, 0.08), 6.0, -1.0, 0.5, 1.0, 0.97),
    Material(_M.CROP_DRY, (0.32, 0.50), (0.05, 0.13, 0.08), 15.0, -3.0, 0.8, 1.0, 0.95),
    Material(_M.GRASS, (0.14, 0.24), (0.06, 0.19, 0.10), 9.0, -4.0, 0.5, 1.0, 0.97),
    Material(_M.ASPHALT, (0.07, 0.13), (0.04, 0.08, 0.04), 28.0, 4.0, 1.5, -0.5, 0.95),
    Material(_M.DIRT, (0.30, 0.42), (0.06, 0.13, 0.06), 19.0, 0.0, 1.0, 0.8, 0.92),
    Material(_M.ROOF_TILE, (0.16, 0.30), (0.04, 0.05, 0.03), 24.0, 1.0, 0.4, -0.5, 0.92),
    # bare metal reflects the cold sky: low emissivity, so metal roofs look cold in the thermal
    Material(_M.ROOF_METAL, (0.40, 0.62), (0.02, 0.03, 0.02), 20.0, -5.0, 0.2, -0.3, 0.35),
    Material(_M.TREE, (0.05, 0.10), (0.18, 0.40, 0.05), 4.0, 1.0, 0.3, 0.6, 0.97),
    Material(_M.WATER, (0.04, 0.08), (0.02, 0.08, 0.05), 2.5, 6.0, 3.0, 0.0, 0.98),
    Material(_M.CONCRETE, (0.38, 0.55), (0.04, 0.08, 0.04), 17.0, 3.0, 1.5, -0.5, 0.92),
)

if [m.id for m in MATERIALS] != list(MaterialId):
    raise RuntimeError("MATERIALS must hold one record per MaterialId, in id order")

# Field materials and the probability that a field is sown with each.
FIELD_MATERIALS: tuple[tuple[MaterialId, float], ...] = (
    (MaterialId.CROP_GREEN, 0.35),
    (MaterialId.CROP_DRY, 0.25),
    (MaterialId.SOIL, 0.2),
    (MaterialId.GRASS, 0.2),
)


@dataclass(frozen=True)
class MaterialArrays:
    """The table as read-only float64 arrays indexed by material id (M materials).

    ``albedo``: (M, 2); ``texture``: (M, 3); the others: (M,).
    """

    albedo: np.ndarray
    texture: np.ndarray
    heating: np.ndarray
    night_offset: np.ndarray
    lag_h: np.ndarray
    moisture_coupling: np.ndarray
    emissivity: np.ndarray


@lru_cache(maxsize=1)
def material_arrays() -> MaterialArrays:
    """Per-material numpy arrays derived from :data:`MATERIALS` (cached, read-only)."""

    def column(values: list) -> np.ndarray:
        array = np.array(values, dtype=np.float64)
        array.setflags(write=False)
        return array

    return MaterialArrays(
        albedo=column([m.albedo for m in MATERIALS]),
        texture=column([m.texture for m in MATERIALS]),
        heating=column([m.heating for m in MATERIALS]),
        night_offset=column([m.night_offset for m in MATERIALS]),
        lag_h=column([m.lag_h for m in MATERIALS]),
        moisture_coupling=column([m.moisture_coupling for m in MATERIALS]),
        emissivity=column([m.emissivity for m in MATERIALS]),
    )
