"""Procedural cross-spectral aerial scenes: the embedded default dataset.

A scene is a top-down view of an agricultural area as seen by a nadir-looking UAV: a rotated,
jittered patchwork of fields (crop rows, stubble, bare soil, grass), roads and dirt tracks,
farmyards with buildings and sheds, trees, hedges and water. The same geometry is rendered twice.

Visible: per-material albedo with multi-scale texture and crop rows, Lambertian sun shading (pitched
roofs have two tilted halves) with cast shadows whose direction and length follow the sun at the
flight's local solar time, sky-light, an auto-exposure camera with shot and read noise (so dusk and
night images are dark, noisy and flat), gamma and haze.

Thermal (long-wave IR): per-material surface temperature
``T = T_air(t) + A_m * q_m(t - lag_m) + N_m * night(t)``, with ``q`` the solar load on the surface
(lagged per material: water and asphalt store heat), ``A_m`` the solar heating amplitude and ``N_m``
the night-time offset (water and asphalt warm at night, grass and metal roofs cold), so contrasts
invert between day and night. Shadows cool the ground, and with thermal lag the shadow of an
earlier sun position persists. Apparent temperature mixes in the cold sky through the emissivity
(metal roofs reflect the sky and look cold). Then heat-diffusion blur, a sensor of lower resolution,
fixed-pattern column/row noise, low-frequency non-uniformity (vignetting and a gradient), temporal
noise, upsampling to the visible grid, and per-image 1-99 percentile normalisation, as in the
MultiPoint data. Crop rows and albedo texture are mostly lost in the thermal image; shapes persist
with different, sometimes inverted, contrast.

Labels are geometric corners (building and yard corners, field vertices, track junctions, road
bends) that are unoccluded and show two-dimensional structure in both renderings.

Modules: ``flight`` (flight conditions, pair seeds), ``materials`` (the material table), ``sun``
(sun position, irradiance, air temperature), ``layout`` (scene geometry), ``texture``, ``shadows``,
``visible`` and ``thermal`` (the two renderings), ``labels`` (keypoint selection), ``render``
(one pair, one flight) and ``exact`` (the numerics: filters, resampling and elementary functions
built from IEEE-exact operations, so a pair's bytes are the same on every CPU).
"""

from __future__ import annotations

from xspec.data.synthetic.flight import FlightConditions, pair_seed
from xspec.data.synthetic.render import RenderedPair, iter_flight, render_pair
from xspec.data.synthetic.sun import sun_vector

__all__ = [
    "FlightConditions",
    "RenderedPair",
    "iter_flight",
    "pair_seed",
    "render_pair",
    "sun_vector",
]
