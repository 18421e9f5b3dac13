"""The visible rendering: albedo and texture, sun and sky light, shadows, camera, haze."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout import Parcels, Scene
from xspec.data.synthetic.shadows import shadow_mask
from xspec.data.synthetic.sun import sky_irradiance, sun_irradiance


def render_visible(
    rng: np.random.Generator,
    scene: Scene,
    parcels: Parcels,
    sun: np.ndarray,
    haze: float,
    fine: np.ndarray,
    shared: np.ndarray,
) -> np.ndarray:
    """Visible image (H, W) float32 in [0, 1].

    ``sun``: (3,) unit vector towards the sun; ``fine``, ``shared``: (H, W) relative albedo
    texture (:func:`~xspec.data.synthetic.texture.albedo_texture`).
    """
    h, w = scene.parcel.shape
    noise = fine + shared
    rows = scene.rows
    soil = parcels.soil_albedo[scene.parcel]
    base = parcels.albedo[scene.parcel]
    stripes = np.where(rows < 0, base * (1.0 - rows), base)  # mowing stripes brighten
    albedo = np.where(rows > 0, base * (1.0 - rows) + soil * rows, stripes) * (1.0 + noise)
    albedo = np.clip(albedo, 0.01, 1.0)

    shadow = exact.gaussian_blur(shadow_mask(scene, sun), 0.8)
    incidence = np.clip(exact.dot3(parcels.normal, sun), 0.0, None)[scene.parcel]
    direct = sun_irradiance(sun[2]) * incidence * (1.0 - shadow)
    sky = sky_irradiance(sun[2]) * (1.0 - 0.1 * shadow)
    radiance = albedo * (direct + sky)

    gain = min(0.20 / float(radiance.mean()), 40.0)  # auto-exposure with a maximum gain
    signal = radiance * gain
    read = 0.0006 * gain
    noise_std = np.sqrt(0.0002 * signal + read * read)
    signal = signal + noise_std * rng.standard_normal((h, w)).astype(np.float32)
    image = exact.unit_power(np.clip(signal, 0.0, 1.0), 1.0 / 2.2)  # gamma
    airlight = min(1.8 * float(image.mean()), 0.85)
    image = (1.0 - haze) * image + haze * airlight
    image = exact.gaussian_blur(image.astype(np.float32), 0.5)
    return np.clip(image, 0.0, 1.0).astype(np.float32)
