"""The rasterised scene: parcel and occlusion-layer maps, per-parcel properties, shadow casters
and corner candidates, filled in by the layout modules and read by the renderers."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from xspec.data.synthetic.materials import MaterialId, material_arrays

# Occlusion layers: a corner is kept only if nothing of a higher layer covers it.
LAYER_GROUND, LAYER_YARD, LAYER_BUILDING, LAYER_TREE = 0, 1, 2, 3

FLAT = (0.0, 0.0, 1.0)


@dataclass
class Scene:
    """Rasterised geometry.

    ``parcel``: (H, W) int32 index into the per-parcel lists (``material``, ``albedo``,
    ``temp_offset``, ``normal``; parcel 0 is the background); ``layer``: (H, W) uint8 occlusion
    layer; ``rows``: (H, W) float32 share of bare soil between crop rows (negative: mowing
    stripes); ``corners``: candidate keypoints (x, y, layer); ``polygons``: shadow-casting
    footprints ((P, 2) (x, y), height px); ``discs``: tree crowns (x, y, radius, height px).
    """

    parcel: np.ndarray
    layer: np.ndarray
    rows: np.ndarray
    material: list[int] = field(default_factory=list)
    albedo: list[float] = field(default_factory=list)
    temp_offset: list[float] = field(default_factory=list)
    normal: list[tuple[float, float, float]] = field(default_factory=list)
    corners: list[tuple[float, float, int]] = field(default_factory=list)
    polygons: list[tuple[np.ndarray, float]] = field(default_factory=list)
    discs: list[tuple[float, float, float, float]] = field(default_factory=list)

    @classmethod
    def empty(cls, height: int, width: int) -> Scene:
        return cls(
            parcel=np.zeros((height, width), np.int32),
            layer=np.zeros((height, width), np.uint8),
            rows=np.zeros((height, width), np.float32),
        )

    def add_parcel(
        self,
        rng: np.random.Generator,
        material: MaterialId,
        normal: tuple[float, float, float] = FLAT,
    ) -> int:
        """A new parcel of ``material`` with its own albedo and temperature offset; its index."""
        lo, hi = material_arrays().albedo[material]
        self.material.append(int(material))
        self.albedo.append(float(rng.uniform(lo, hi)))
        self.temp_offset.append(float(rng.normal(0.0, 1.2)))
        self.normal.append(normal)
        return len(self.material) - 1

    def fill(self, poly: np.ndarray, pid: int, layer: int) -> None:
        """Fill polygon (P, 2) float (x, y) with parcel ``pid`` on ``layer``."""
        pts = [np.round(poly).astype(np.int32)]
        cv2.fillPoly(self.parcel, pts, int(pid))
        cv2.fillPoly(self.layer, pts, int(layer))

    def stroke(self, line: np.ndarray, pid: int, layer: int, thickness: int) -> None:
        """Draw the open polyline (P, 2) int32 (x, y) ``thickness`` px wide."""
        cv2.polylines(self.parcel, [line], False, int(pid), thickness)
        cv2.polylines(self.layer, [line], False, int(layer), thickness)

    def disc(self, x: float, y: float, radius: float, pid: int, layer: int) -> None:
        """Fill the disc of ``radius`` around (x, y), all rounded to pixels."""
        centre, r = (int(round(x)), int(round(y))), int(round(radius))
        cv2.circle(self.parcel, centre, r, int(pid), -1)
        cv2.circle(self.layer, centre, r, int(layer), -1)


@dataclass(frozen=True)
class Parcels:
    """Per-parcel arrays for the renderers, P parcels.

    ``material``: (P,) int64; ``albedo``: (P,) float32; ``albedo_z``: (P,) float64, the albedo
    relative to the material's range (-0.5 .. 0.5); ``soil_albedo``: (P,) float32, albedo of the
    soil between the crop rows (0 where there are none); ``temp_offset``: (P,) float64 [K];
    ``normal``: (P, 3) float64 surface normals.
    """

    material: np.ndarray
    albedo: np.ndarray
    albedo_z: np.ndarray
    soil_albedo: np.ndarray
    temp_offset: np.ndarray
    normal: np.ndarray


def parcel_arrays(scene: Scene) -> Parcels:
    albedo_range = material_arrays().albedo
    material = np.asarray(scene.material, np.int64)
    crops = np.isin(material, [MaterialId.CROP_GREEN, MaterialId.CROP_DRY])
    soil_albedo = np.where(crops, np.mean(albedo_range[MaterialId.SOIL]), 0.0)
    return Parcels(
        material=material,
        albedo=np.asarray(scene.albedo, np.float32),
        albedo_z=(np.asarray(scene.albedo) - albedo_range[material].mean(1))
        / np.ptp(albedo_range[material], axis=1),
        soil_albedo=soil_albedo.astype(np.float32),
        temp_offset=np.asarray(scene.temp_offset, np.float64),
        normal=np.asarray(scene.normal, np.float64),
    )
