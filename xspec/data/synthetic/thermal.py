"""The thermal (long-wave IR) rendering: surface temperature, emission, sensor, normalisation.

Surface temperature per parcel is ``T = T_air(t) + A_m * q_m(t - lag_m) + N_m * night(t)`` plus
parcel and texture terms, with ``q`` the solar load on the surface and ``A_m``, ``N_m``,
``lag_m`` from the material table.
"""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout import Parcels, Scene
from xspec.data.synthetic.materials import MaterialId, material_arrays
from xspec.data.synthetic.shadows import shadow_mask
from xspec.data.synthetic.sun import air_temperature, sun_irradiance, sun_vector
from xspec.data.synthetic.texture import smooth_noise

# How the relative albedo of a parcel, or of a texture patch, shows in its temperature.
PARCEL_DAY_K = 6.0  # K per unit of normalised albedo at full sun
PARCEL_NIGHT_K = 1.5
SHARED_DAY = 1.5  # relative heating change per relative albedo change
SHARED_NIGHT_K = 6.0  # K per unit relative albedo change at night (wet ground stays warm)
INDEPENDENT_K = 0.3  # K of temperature variation with no visible counterpart

# Thermal sensor: effective resolution factor and noise, in kelvin before normalisation.
THERMAL_DOWNSAMPLE = 2.5
HEAT_DIFFUSION_SIGMA = 1.2  # px at full resolution
THERMAL_PSF_SIGMA = 0.8  # px at sensor resolution
NETD = 0.08
FPN_COLUMN = 0.15
FPN_ROW = 0.08
VIGNETTE = 1.5


def surface_temperature(
    rng: np.random.Generator,
    scene: Scene,
    parcels: Parcels,
    hour: float,
    heading: float,
    shared: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Surface temperature (H, W) float64 [deg C] and the air temperature.

    ``heading``: azimuth of the image's up direction [rad]; ``shared``: (H, W) the texture
    shared with the visible image (:func:`~xspec.data.synthetic.texture.albedo_texture`).
    """
    table = material_arrays()
    material = parcels.material
    h, w = scene.parcel.shape
    t_air = air_temperature(hour)
    night = float(np.clip(1.0 - sun_vector(hour - 2.0, heading)[2] / 0.25, 0.0, 1.0))

    # solar load per parcel, each material with its own thermal lag
    suns = sun_vector(hour - table.lag_h[material], heading)  # (P, 3)
    load = np.clip(exact.dot3(parcels.normal, suns), 0.0, None) * sun_irradiance(suns[:, 2])
    heat = table.heating[material] * load
    # brighter (drier, sparser) parcels of a natural material heat more by day; paved ones less
    bright = parcels.albedo_z * table.moisture_coupling[material]
    offset = parcels.temp_offset + bright * (PARCEL_DAY_K * load - PARCEL_NIGHT_K * night)
    temp = t_air + heat + table.night_offset[material] * night + offset
    soil = MaterialId.SOIL
    soil_temp = t_air + table.heating[soil] * load + table.night_offset[soil] * night + offset

    rows = np.clip(scene.rows, 0.0, None)
    surface = temp[scene.parcel] * (1.0 - rows) + soil_temp[scene.parcel] * rows
    # shadows cool the ground; the shadow of an earlier sun position persists (thermal lag)
    shade_now = shadow_mask(scene, sun_vector(hour - 0.2, heading))
    shade_past = shadow_mask(scene, sun_vector(hour - 1.5, heading))
    shade = np.maximum(0.75 * shade_now, 0.4 * shade_past)
    surface -= heat[scene.parcel] * shade
    coupling = table.moisture_coupling[material][scene.parcel]
    surface += coupling * shared * (SHARED_DAY * heat[scene.parcel] - SHARED_NIGHT_K * night)
    surface += smooth_noise(rng, h, w, 40.0) * INDEPENDENT_K
    return surface, t_air


def render_thermal(
    rng: np.random.Generator,
    scene: Scene,
    parcels: Parcels,
    hour: float,
    heading: float,
    shared: np.ndarray,
) -> np.ndarray:
    """Thermal image (H, W) float32 in [0, 1] after 1-99 percentile normalisation.

    Arguments as for :func:`surface_temperature`.
    """
    h, w = scene.parcel.shape
    surface, t_air = surface_temperature(rng, scene, parcels, hour, heading, shared)
    # metal roofs (low emissivity) mostly reflect the cold sky
    emissivity = material_arrays().emissivity[parcels.material][scene.parcel]
    t_sky = t_air - 25.0
    apparent = (emissivity * surface + (1.0 - emissivity) * t_sky).astype(np.float32)
    apparent = exact.gaussian_blur(apparent, HEAT_DIFFUSION_SIGMA)
    image = _sensor(rng, apparent)
    lo, hi = np.percentile(image, [1.0, 99.0])
    return np.clip((image - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)


def _sensor(rng: np.random.Generator, apparent: np.ndarray) -> np.ndarray:
    """What a sensor of lower resolution makes of the apparent temperature (H, W) float32:
    optics, sampling, non-uniformity and noise at sensor resolution, upsampled back to (H, W)."""
    h, w = apparent.shape
    sh, sw = int(round(h / THERMAL_DOWNSAMPLE)), int(round(w / THERMAL_DOWNSAMPLE))
    sensor = exact.resize(apparent, sh, sw, "area")
    sensor = exact.gaussian_blur(sensor, THERMAL_PSF_SIGMA)
    yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float32)
    u, v = (xx - sw / 2) / (sw / 2), (yy - sh / 2) / (sh / 2)
    r2 = u * u + v * v
    gradient = rng.normal(0, 0.8) * (xx / sw - 0.5) + rng.normal(0, 0.8) * (yy / sh - 0.5)
    sensor = sensor - VIGNETTE * rng.uniform(0.5, 1.5) * r2 + gradient
    sensor = (
        sensor + FPN_COLUMN * rng.standard_normal((1, sw)) + FPN_ROW * rng.standard_normal((sh, 1))
    )
    sensor = sensor + NETD * rng.standard_normal((sh, sw))
    return exact.resize(sensor.astype(np.float32), h, w, "linear")
