"""Random fields: smooth noise and the per-material albedo texture."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout import Parcels, Scene
from xspec.data.synthetic.materials import material_arrays


def smooth_noise(rng: np.random.Generator, height: int, width: int, cell: float) -> np.ndarray:
    """Zero-mean, unit-ish std noise (H, W) float32 with correlation length ~``cell`` px."""
    gh, gw = max(int(height / cell) + 2, 2), max(int(width / cell) + 2, 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    return exact.resize(coarse, height, width, "cubic")


def albedo_texture(
    rng: np.random.Generator, scene: Scene, parcels: Parcels
) -> tuple[np.ndarray, np.ndarray]:
    """Relative albedo variation, fine (visible only) and moisture-driven (shared): (H, W) each.

    The shared part stands for soil moisture and canopy density: wetter or denser patches are
    darker in the visible and, through evaporation, cooler by day (warmer at night).
    """
    h, w = scene.parcel.shape
    tex = material_arrays().texture[parcels.material][scene.parcel]
    fine = tex[..., 0] * rng.standard_normal((h, w)).astype(np.float32)
    shared = tex[..., 1] * smooth_noise(rng, h, w, 8.0) + tex[..., 2] * smooth_noise(
        rng, h, w, 60.0
    )
    return fine, shared
