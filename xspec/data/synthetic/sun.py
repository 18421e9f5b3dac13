"""Sun position, irradiance and air temperature over the day of a flight.

The elementary functions come from :mod:`xspec.data.synthetic.exact`, so the sun (and with it
every rendered pixel) is the same on every CPU.
"""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact

LATITUDE = np.deg2rad(47.4)  # the MultiPoint flights were flown in Switzerland
DECLINATION = np.deg2rad(15.0)  # late spring
_SIN_LAT, _COS_LAT = float(exact.sin(LATITUDE)), float(exact.cos(LATITUDE))
_SIN_DEC, _COS_DEC = float(exact.sin(DECLINATION)), float(exact.cos(DECLINATION))


def sun_vector(hour: float | np.ndarray, heading: float) -> np.ndarray:
    """Unit vector towards the sun in image axes (x right, y down, z up).

    ``hour``: scalar or (K,) local solar time; ``heading``: azimuth of the image's up direction
    in radians. Returns (3,) or (K, 3); z < 0 means the sun is below the horizon.
    """
    hour_angle = np.deg2rad(15.0 * (np.asarray(hour, dtype=np.float64) - 12.0))
    cos_ha = exact.cos(hour_angle)
    sin_el = _SIN_LAT * _SIN_DEC + _COS_LAT * _COS_DEC * cos_ha
    cos_el = np.sqrt(np.clip(1.0 - sin_el * sin_el, 0.0, 1.0))
    east = -_COS_DEC * exact.sin(hour_angle)
    north = _COS_LAT * _SIN_DEC - _SIN_LAT * _COS_DEC * cos_ha
    azimuth = exact.arctan2(east, north) - heading
    return np.stack([exact.sin(azimuth) * cos_el, -exact.cos(azimuth) * cos_el, sin_el], axis=-1)


def sun_irradiance(sin_el: float | np.ndarray) -> np.ndarray:
    """Direct normal irradiance (relative), with air-mass attenuation and a soft horizon.

    ``sin_el``: scalar or (K,) sine of the sun's elevation; returns the same shape.
    """
    s = np.asarray(sin_el, dtype=np.float64)
    horizon = np.clip(s / 0.03, 0.0, 1.0)
    return horizon * exact.exp(-0.2 / np.maximum(s, 0.05))


def sky_irradiance(sin_el: float) -> float:
    """Diffuse sky light, through civil twilight down to a faint night floor."""
    el_deg = np.rad2deg(exact.arcsin(np.clip(sin_el, -1.0, 1.0)))
    twilight = 1.0 / (1.0 + exact.exp(-(el_deg + 3.0) / 1.5))
    return float(0.22 * twilight * (0.35 + 0.65 * np.sqrt(max(sin_el, 0.0))) + 0.004)


def air_temperature(hour: float) -> float:
    """Diurnal air temperature [deg C], minimum near sunrise, maximum mid-afternoon."""
    return float(14.0 + 7.0 * exact.cos(2.0 * np.pi * (hour - 15.0) / 24.0))
