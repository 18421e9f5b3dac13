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
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "FlightConditions",
    "RenderedPair",
    "iter_flight",
    "pair_seed",
    "render_pair",
]

# --------------------------------------------------------------------------------------------
# Public types


@dataclass(frozen=True)
class FlightConditions:
    """Conditions shared by all pairs of one flight.

    ``hour`` is local solar time in [0, 24); it sets the sun position (shading, shadows) and the
    material temperatures. ``haze`` in [0, 1] veils the visible image.
    """

    name: str
    hour: float
    split: str
    pairs: int
    haze: float = 0.1

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("FlightConditions.name must be a non-empty string")
        if not 0.0 <= self.hour < 24.0:
            raise ValueError(f"FlightConditions {self.name!r}: hour={self.hour} not in [0, 24)")
        if self.split not in ("train", "test"):
            raise ValueError(
                f"FlightConditions {self.name!r}: split={self.split!r} must be 'train' or 'test'"
            )
        if self.pairs < 0:
            raise ValueError(f"FlightConditions {self.name!r}: pairs={self.pairs} must be >= 0")
        if not 0.0 <= self.haze <= 1.0:
            raise ValueError(f"FlightConditions {self.name!r}: haze={self.haze} not in [0, 1]")


@dataclass(frozen=True)
class RenderedPair:
    """One aligned pair. ``optical``, ``thermal``: (H, W) float32 in [0, 1];
    ``keypoints``: (N, 2) int64 (row, col) corners present in both spectra."""

    optical: np.ndarray
    thermal: np.ndarray
    keypoints: np.ndarray


# --------------------------------------------------------------------------------------------
# Materials

SOIL, CROP_GREEN, CROP_DRY, GRASS, ASPHALT, DIRT, ROOF_TILE, ROOF_METAL, TREE, WATER, CONCRETE = (
    range(11)
)

# Per material: visible albedo range, visible texture amplitudes (fine, medium, coarse), solar
# heating amplitude A [K at full sun], night offset N [K], thermal lag [h], emissivity.
_ALBEDO = np.array(
    [
        [0.18, 0.34],
        [0.09, 0.18],
        [0.32, 0.50],
        [0.14, 0.24],
        [0.07, 0.13],
        [0.30, 0.42],
        [0.16, 0.30],
        [0.40, 0.62],
        [0.05, 0.10],
        [0.04, 0.08],
        [0.38, 0.55],
    ]
)
_TEX = np.array(
    [
        [0.06, 0.19, 0.10],
        [0.07, 0.16, 0.08],
        [0.05, 0.13, 0.08],
        [0.06, 0.19, 0.10],
        [0.04, 0.08, 0.04],
        [0.06, 0.13, 0.06],
        [0.04, 0.05, 0.03],
        [0.02, 0.03, 0.02],
        [0.18, 0.40, 0.05],
        [0.02, 0.08, 0.05],
        [0.04, 0.08, 0.04],
    ]
)
_HEAT_A = np.array([22.0, 6.0, 15.0, 9.0, 28.0, 19.0, 24.0, 20.0, 4.0, 2.5, 17.0])
_NIGHT_N = np.array([-2.0, -1.0, -3.0, -4.0, 4.0, 0.0, 1.0, -5.0, 1.0, 6.0, 3.0])
_LAG_H = np.array([1.0, 0.5, 0.8, 0.5, 1.5, 1.0, 0.4, 0.2, 0.3, 3.0, 1.5])
# Sign and strength of the link between relative albedo and temperature (moisture, canopy).
_MOISTURE_COUPLING = np.array([1.0, 1.0, 1.0, 1.0, -0.5, 0.8, -0.5, -0.3, 0.6, 0.0, -0.5])
_PARCEL_DAY_K = 6.0  # K per unit of normalised albedo at full sun
_PARCEL_NIGHT_K = 1.5
_SHARED_DAY = 1.5  # relative heating change per relative albedo change
_SHARED_NIGHT_K = 6.0  # K per unit relative albedo change at night (wet ground stays warm)
_INDEPENDENT_K = 0.3  # K of temperature variation with no visible counterpart
_EMISSIVITY = np.array([0.93, 0.97, 0.95, 0.97, 0.95, 0.92, 0.92, 0.35, 0.97, 0.98, 0.92])

# Occlusion layers: a corner is kept only if nothing of a higher layer covers it.
_LAYER_GROUND, _LAYER_YARD, _LAYER_BUILDING, _LAYER_TREE = 0, 1, 2, 3

_LATITUDE = np.deg2rad(47.4)  # the MultiPoint flights were flown in Switzerland
_DECLINATION = np.deg2rad(15.0)  # late spring

# Thermal sensor: effective resolution factor and noise, in kelvin before normalisation.
_THERMAL_DOWNSAMPLE = 2.5
_HEAT_DIFFUSION_SIGMA = 1.2  # px at full resolution
_THERMAL_PSF_SIGMA = 0.8  # px at sensor resolution
_NETD = 0.08
_FPN_COLUMN = 0.15
_FPN_ROW = 0.08
_VIGNETTE = 1.5


# --------------------------------------------------------------------------------------------
# Sun


def sun_vector(hour: float | np.ndarray, heading: float) -> np.ndarray:
    """Unit vector towards the sun in image axes (x right, y down, z up).

    ``hour``: scalar or (K,) local solar time; ``heading``: azimuth of the image's up direction
    in radians. Returns (3,) or (K, 3); z < 0 means the sun is below the horizon.
    """
    hour_angle = np.deg2rad(15.0 * (np.asarray(hour, dtype=np.float64) - 12.0))
    sin_el = np.sin(_LATITUDE) * np.sin(_DECLINATION) + np.cos(_LATITUDE) * np.cos(
        _DECLINATION
    ) * np.cos(hour_angle)
    cos_el = np.sqrt(np.clip(1.0 - sin_el**2, 0.0, 1.0))
    # azimuth from north, clockwise (east positive): afternoon sun in the west
    east = -np.cos(_DECLINATION) * np.sin(hour_angle)
    north = np.cos(_LATITUDE) * np.sin(_DECLINATION) - np.sin(_LATITUDE) * np.cos(
        _DECLINATION
    ) * np.cos(hour_angle)
    azimuth = np.arctan2(east, north) - heading
    return np.stack([np.sin(azimuth) * cos_el, -np.cos(azimuth) * cos_el, sin_el], axis=-1)


def _sun_irradiance(sin_el: float | np.ndarray) -> np.ndarray:
    """Direct normal irradiance (relative), with air-mass attenuation and a soft horizon."""
    s = np.asarray(sin_el, dtype=np.float64)
    horizon = np.clip(s / 0.03, 0.0, 1.0)
    return horizon * np.exp(-0.2 / np.maximum(s, 0.05))


def _sky_irradiance(sin_el: float) -> float:
    """Diffuse sky light, through civil twilight down to a faint night floor."""
    el_deg = np.rad2deg(np.arcsin(np.clip(sin_el, -1.0, 1.0)))
    twilight = 1.0 / (1.0 + np.exp(-(el_deg + 3.0) / 1.5))
    return float(0.22 * twilight * (0.35 + 0.65 * np.sqrt(max(sin_el, 0.0))) + 0.004)


def _air_temperature(hour: float) -> float:
    """Diurnal air temperature [deg C], minimum near sunrise, maximum mid-afternoon."""
    return 14.0 + 7.0 * np.cos(2.0 * np.pi * (hour - 15.0) / 24.0)


# --------------------------------------------------------------------------------------------
# Scene geometry


@dataclass
class _Scene:
    """Rasterised geometry. ``parcel``: (H, W) int32 index into the per-parcel lists;
    ``layer``: (H, W) uint8 occlusion layer; ``rows``: (H, W) float32 share of bare soil between
    crop rows; ``corners``: candidate keypoints (x, y) with their occlusion layer."""

    parcel: np.ndarray
    layer: np.ndarray
    rows: np.ndarray
    material: list[int] = field(default_factory=list)
    albedo: list[float] = field(default_factory=list)
    temp_offset: list[float] = field(default_factory=list)
    normal: list[tuple[float, float, float]] = field(default_factory=list)
    corners: list[tuple[float, float, int]] = field(default_factory=list)
    polygons: list[tuple[np.ndarray, float]] = field(
        default_factory=list
    )  # shadow casters (P, 2), height
    discs: list[tuple[float, float, float, float]] = field(
        default_factory=list
    )  # x, y, radius, height

    def add_parcel(
        self,
        rng: np.random.Generator,
        material: int,
        normal: tuple[float, float, float] = (0.0, 0.0, 1.0),
    ) -> int:
        lo, hi = _ALBEDO[material]
        self.material.append(material)
        self.albedo.append(float(rng.uniform(lo, hi)))
        self.temp_offset.append(float(rng.normal(0.0, 1.2)))
        self.normal.append(normal)
        return len(self.material) - 1


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _fill(scene: _Scene, poly: np.ndarray, pid: int, layer: int) -> None:
    """Fill polygon (P, 2) float (x, y) with parcel ``pid``."""
    pts = [np.round(poly).astype(np.int32)]
    cv2.fillPoly(scene.parcel, pts, int(pid))
    cv2.fillPoly(scene.layer, pts, int(layer))


def _cuts(rng: np.random.Generator, extent: float, lo: float, hi: float) -> np.ndarray:
    """Random cut positions covering [-extent, extent] with gaps in [lo, hi]."""
    gaps = rng.uniform(lo, hi, size=int(2 * extent / lo) + 2)
    cuts = -extent + np.concatenate([[0.0], np.cumsum(gaps)])
    return cuts[: np.searchsorted(cuts, extent) + 1]


def _fields(rng: np.random.Generator, scene: _Scene, height: int, width: int) -> list[np.ndarray]:
    """Rotated, jittered grid of fields with crop rows.

    Returns the grid's node lines, each (K, 2) (x, y), where tracks and hedges may run.
    """
    theta = rng.uniform(0, np.pi)
    centre = np.array([width / 2, height / 2]) + rng.uniform(-40, 40, 2)
    extent = 0.5 * np.hypot(height, width) + 60
    us = _cuts(rng, extent, 70, 230)
    vs = _cuts(rng, extent, 55, 200)
    uu, vv = np.meshgrid(us, vs)
    nodes = np.stack([uu, vv], -1) + rng.normal(0, 4.0, size=uu.shape + (2,))
    nodes = nodes @ _rot(theta).T + centre  # (V, U, 2) image coordinates
    kinds = [CROP_GREEN, CROP_DRY, SOIL, GRASS]
    for j in range(len(vs) - 1):
        for i in range(len(us) - 1):
            quad = np.array([nodes[j, i], nodes[j, i + 1], nodes[j + 1, i + 1], nodes[j + 1, i]])
            lo, hi = quad.min(0), quad.max(0)
            if hi[0] < 0 or hi[1] < 0 or lo[0] >= width or lo[1] >= height:
                continue
            for part in _split_field(rng, scene, quad):
                material = kinds[rng.choice(4, p=[0.35, 0.25, 0.2, 0.2])]
                pid = scene.add_parcel(rng, material)
                _fill(scene, part, pid, _LAYER_GROUND)
                _rows(rng, scene, part, pid, material, theta)
    for j in range(len(vs)):
        for i in range(len(us)):
            scene.corners.append((nodes[j, i, 0], nodes[j, i, 1], _LAYER_GROUND))
    lines = [nodes[j] for j in range(len(vs))] + [nodes[:, i] for i in range(len(us))]
    return lines


def _split_field(rng: np.random.Generator, scene: _Scene, quad: np.ndarray) -> list[np.ndarray]:
    """Split a field quad (4, 2) in two across a random pair of opposite edges, sometimes twice;
    the new T-junctions on the edges become corner candidates."""
    if rng.uniform() > 0.55:
        return [quad]
    q = np.roll(quad, -int(rng.integers(0, 2)), axis=0)
    ta, tb = rng.uniform(0.25, 0.75, 2)
    a, b = q[0] + ta * (q[1] - q[0]), q[3] + tb * (q[2] - q[3])
    scene.corners.extend([(a[0], a[1], _LAYER_GROUND), (b[0], b[1], _LAYER_GROUND)])
    parts = [np.array([q[0], a, b, q[3]]), np.array([a, q[1], q[2], b])]
    if rng.uniform() < 0.3:
        k = int(rng.integers(0, 2))
        return parts[:k] + _split_field(rng, scene, np.roll(parts[k], -1, axis=0)) + parts[k + 1 :]
    return parts


def _segment_intersections(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Crossings of polyline ``a`` (P, 2) with polyline ``b`` (Q, 2): (K, 2) points."""
    p, r = a[:-1, None, :], (a[1:] - a[:-1])[:, None, :]
    q, s = b[None, :-1, :], (b[1:] - b[:-1])[None, :, :]
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    hit = (np.abs(denom) > 1e-9) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return (p + t[..., None] * r)[hit]


def _rows(
    rng: np.random.Generator, scene: _Scene, quad: np.ndarray, pid: int, material: int, theta: float
) -> None:
    """Crop rows (or plough furrows, mowing stripes) inside one field, into ``scene.rows``."""
    h, w = scene.rows.shape
    x0, y0 = np.clip(np.floor(quad.min(0)).astype(int), 0, [w, h])
    x1, y1 = np.clip(np.ceil(quad.max(0)).astype(int) + 1, 0, [w, h])
    if x1 <= x0 or y1 <= y0:
        return
    if material in (CROP_GREEN, CROP_DRY):
        spacing, duty, depth = rng.uniform(3.5, 9.0), rng.uniform(0.3, 0.6), rng.uniform(0.5, 1.0)
    elif material == SOIL:
        spacing, duty, depth = rng.uniform(3.0, 6.0), 0.5, rng.uniform(0.0, 0.4)
    else:  # grass: broad mowing stripes; they modulate the albedo only (handled via depth < 0)
        spacing, duty, depth = rng.uniform(14.0, 30.0), 0.5, -rng.uniform(0.0, 0.35)
    angle = theta + rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.03)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    phase = (xx * np.cos(angle) + yy * np.sin(angle)) / spacing + rng.uniform()
    profile = np.clip((np.abs((phase % 1.0) - 0.5) * 2.0 - (1.0 - duty)) / 0.15 + 0.5, 0.0, 1.0)
    inside = scene.parcel[y0:y1, x0:x1] == pid
    scene.rows[y0:y1, x0:x1][inside] = (depth * profile)[inside]


def _polyline(rng: np.random.Generator, height: int, width: int, bends: int) -> np.ndarray:
    """A gently bending line crossing the image, (P, 2) float (x, y)."""
    centre = np.array([width, height]) * rng.uniform(0.2, 0.8, 2)
    direction = rng.uniform(0, 2 * np.pi)
    length = np.hypot(height, width) * 1.4
    ts = np.linspace(-0.5, 0.5, bends + 2) * length
    d = np.array([np.cos(direction), np.sin(direction)])
    n = np.array([-d[1], d[0]])
    offsets = np.concatenate([[0.0], rng.normal(0, 25, bends), [0.0]])
    return centre + ts[:, None] * d + offsets[:, None] * n


def _roads(
    rng: np.random.Generator, scene: _Scene, grid_lines: list[np.ndarray], height: int, width: int
) -> None:
    """An asphalt road crossing the image and dirt tracks along some field boundaries."""
    h, w = height, width
    if rng.uniform() < 0.75:
        road = _polyline(rng, h, w, int(rng.integers(1, 4)))
        pid = scene.add_parcel(rng, ASPHALT)
        thickness = int(rng.integers(7, 13))
        cv2.polylines(scene.parcel, [np.round(road).astype(np.int32)], False, pid, thickness)
        cv2.polylines(
            scene.layer, [np.round(road).astype(np.int32)], False, _LAYER_GROUND, thickness
        )
        for x, y in road[1:-1]:
            scene.corners.append((x, y, _LAYER_GROUND))
        for line in grid_lines:  # T and X junctions of the road with field boundaries
            for x, y in _segment_intersections(road, line):
                scene.corners.append((x, y, _LAYER_GROUND))
    n_tracks = int(rng.integers(1, 4))
    for k in rng.permutation(len(grid_lines))[:n_tracks]:
        line = grid_lines[k]
        pid = scene.add_parcel(rng, DIRT)
        thickness = int(rng.integers(3, 6))
        pts = [np.round(line).astype(np.int32)]
        cv2.polylines(scene.parcel, pts, False, pid, thickness)
        cv2.polylines(scene.layer, pts, False, _LAYER_GROUND, thickness)


def _water(rng: np.random.Generator, scene: _Scene, height: int, width: int) -> None:
    """Ponds (smooth blobs) and streams (meandering polylines); no corners."""
    if rng.uniform() < 0.45:
        centre = np.array([width, height]) * rng.uniform(0.1, 0.9, 2)
        angles = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        radius = rng.uniform(15, 50)
        harmonics = sum(
            rng.normal(0, 0.12) * np.cos(k * angles + rng.uniform(0, 2 * np.pi)) for k in (2, 3, 4)
        )
        r = radius * (1.0 + harmonics) * np.array([1.0, rng.uniform(0.5, 1.0)])[:, None]
        blob = (
            centre
            + (_rot(rng.uniform(0, np.pi)) @ (r * np.stack([np.cos(angles), np.sin(angles)]))).T
        )
        _fill(scene, blob, scene.add_parcel(rng, WATER), _LAYER_GROUND)
    if rng.uniform() < 0.3:
        line = _polyline(rng, height, width, 0)
        t = np.linspace(0, 1, 60)[:, None]
        d = line[-1] - line[0]
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        meander = 18 * np.sin(2 * np.pi * (t * rng.uniform(2, 5) + rng.uniform())) * n
        pts = [np.round(line[0] + t * d + meander).astype(np.int32)]
        thickness = int(rng.integers(3, 9))
        cv2.polylines(scene.parcel, pts, False, scene.add_parcel(rng, WATER), thickness)
        cv2.polylines(scene.layer, pts, False, _LAYER_GROUND, thickness)


def _box(centre: np.ndarray, size: np.ndarray, theta: float) -> np.ndarray:
    """Rotated rectangle, (4, 2) (x, y)."""
    half = size / 2
    local = np.array(
        [[-half[0], -half[1]], [half[0], -half[1]], [half[0], half[1]], [-half[0], half[1]]]
    )
    return centre + local @ _rot(theta).T


def _shed(rng: np.random.Generator, scene: _Scene, centre: np.ndarray, theta: float) -> None:
    """A small flat-roofed shed, container or hay stack: a low box with 4 corners."""
    box = _box(centre, rng.uniform([7, 5], [16, 10]), theta)
    scene.polygons.append((box, rng.uniform(2.5, 6.0)))
    _fill(
        scene,
        box,
        scene.add_parcel(rng, ROOF_METAL if rng.uniform() < 0.5 else CONCRETE),
        _LAYER_BUILDING,
    )
    for x, y in box:
        scene.corners.append((x, y, _LAYER_BUILDING))


def _building(rng: np.random.Generator, scene: _Scene, centre: np.ndarray, theta: float) -> None:
    """A rectangular or L-shaped building, each wing with a pitched or flat roof."""
    size = rng.uniform([16, 12], [48, 30])
    wings = [(centre, size)]
    if rng.uniform() < 0.3:  # L-shape: a second wing at one end, perpendicular
        side = rng.choice([-1.0, 1.0])
        wing = np.array([rng.uniform(0.35, 0.6) * size[0], rng.uniform(1.2, 2.0) * size[1]])
        offset = np.array(
            [side * (size[0] - wing[0]) / 2, (wing[1] - size[1]) / 2 * rng.choice([-1.0, 1.0])]
        )
        wings.append((centre + _rot(theta) @ offset, wing))
    height_px = rng.uniform(8, 22)
    metal = rng.uniform() < 0.3
    flat = rng.uniform() < 0.25
    material = ROOF_METAL if metal else ROOF_TILE
    footprints = []
    for c, s in wings:
        box = _box(c, s, theta)
        footprints.append(box)
        scene.polygons.append((box, height_px))
        if flat:
            _fill(scene, box, scene.add_parcel(rng, material), _LAYER_BUILDING)
            continue
        # pitched roof: ridge along the long axis, two halves tilted by the roof pitch
        long_x = s[0] >= s[1]
        pitch = np.deg2rad(rng.uniform(25, 40))
        axis = _rot(theta) @ (np.array([0.0, 1.0]) if long_x else np.array([1.0, 0.0]))
        a, b, c2, d = box
        halves = [
            np.array([a, b, (b + c2) / 2, (a + d) / 2]),
            np.array([(a + d) / 2, (b + c2) / 2, c2, d]),
        ]
        if not long_x:
            halves = [
                np.array([a, (a + b) / 2, (c2 + d) / 2, d]),
                np.array([(a + b) / 2, b, c2, (c2 + d) / 2]),
            ]
        for sign, half in zip((-1.0, 1.0), halves, strict=True):
            n = (sign * np.sin(pitch) * axis[0], sign * np.sin(pitch) * axis[1], np.cos(pitch))
            _fill(scene, half, scene.add_parcel(rng, material, n), _LAYER_BUILDING)
    # the outer corners of the union; the inner corner of an L is kept too (it is a corner)
    for box in footprints:
        for x, y in box:
            scene.corners.append((x, y, _LAYER_BUILDING))


def _farmyards(rng: np.random.Generator, scene: _Scene, height: int, width: int) -> None:
    """Concrete yards with a few buildings aligned to them, plus some isolated buildings."""
    for _ in range(int(rng.choice([1, 1, 2, 2, 3]))):
        centre = np.array([width, height]) * rng.uniform(0.1, 0.9, 2)
        theta = rng.uniform(0, np.pi)
        size = rng.uniform([70, 50], [170, 120])
        yard = _box(centre, size, theta)
        _fill(scene, yard, scene.add_parcel(rng, CONCRETE), _LAYER_YARD)
        for x, y in yard:
            scene.corners.append((x, y, _LAYER_YARD))
        for _ in range(int(rng.integers(2, 7))):
            offset = rng.uniform(-0.4, 0.4, 2) * size
            _building(
                rng, scene, centre + _rot(theta) @ offset, theta + rng.choice([0.0, np.pi / 2])
            )
        for _ in range(int(rng.integers(2, 7))):
            offset = rng.uniform(-0.45, 0.45, 2) * size
            _shed(rng, scene, centre + _rot(theta) @ offset, theta + rng.normal(0, 0.1))
    for _ in range(int(rng.integers(3, 13))):
        _shed(
            rng,
            scene,
            np.array([width, height]) * rng.uniform(0.05, 0.95, 2),
            rng.uniform(0, np.pi),
        )
    for _ in range(int(rng.integers(1, 6))):
        _building(
            rng,
            scene,
            np.array([width, height]) * rng.uniform(0.05, 0.95, 2),
            rng.uniform(0, np.pi),
        )


def _trees(
    rng: np.random.Generator, scene: _Scene, grid_lines: list[np.ndarray], height: int, width: int
) -> None:
    """Isolated trees, small woods and hedges along field boundaries, as discs."""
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
        steps = max(int(np.linalg.norm(b - a) / 5), 2)
        for t in np.linspace(0.05, 0.95, steps):
            x, y = a + t * (b - a) + rng.normal(0, 1.0, 2)
            discs.append((x, y, rng.uniform(3, 5)))
    for x, y, r in discs:
        pid = scene.add_parcel(rng, TREE)
        cv2.circle(scene.parcel, (int(round(x)), int(round(y))), int(round(r)), pid, -1)
        cv2.circle(scene.layer, (int(round(x)), int(round(y))), int(round(r)), _LAYER_TREE, -1)
        scene.discs.append((x, y, r, rng.uniform(2.0, 3.0) * r))


def _build_scene(rng: np.random.Generator, height: int, width: int) -> _Scene:
    scene = _Scene(
        parcel=np.zeros((height, width), np.int32),
        layer=np.zeros((height, width), np.uint8),
        rows=np.zeros((height, width), np.float32),
    )
    scene.add_parcel(rng, SOIL)  # parcel 0: background, normally fully covered by fields
    grid_lines = _fields(rng, scene, height, width)
    _water(rng, scene, height, width)
    _roads(rng, scene, grid_lines, height, width)
    _farmyards(rng, scene, height, width)
    _trees(rng, scene, grid_lines, height, width)
    # rows belong to the fields; roads, roofs and trees drawn later cover them
    field_like = np.isin(np.asarray(scene.material), [CROP_GREEN, CROP_DRY, SOIL, GRASS])
    scene.rows[~field_like[scene.parcel]] = 0.0
    return scene


# --------------------------------------------------------------------------------------------
# Rendering


def _shadow_mask(scene: _Scene, sun: np.ndarray) -> np.ndarray:
    """Cast shadows (H, W) float32 in {0, 1} for sun direction (3,); empty if the sun is down."""
    mask = np.zeros(scene.parcel.shape, np.uint8)
    if sun[2] <= 0.0:
        return mask.astype(np.float32)
    # shadow geometry uses at least 5 degrees of elevation, so dusk shadows stay finite
    along = sun[:2] / max(sun[2], np.sin(np.deg2rad(5.0)))
    for poly, h in scene.polygons:
        hull = cv2.convexHull(np.round(np.concatenate([poly, poly - h * along])).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    for x, y, r, h in scene.discs:
        dx, dy = -h * along
        p0 = (int(round(x)), int(round(y)))
        cv2.line(mask, p0, (int(round(x + dx)), int(round(y + dy))), 1, max(int(round(2 * r)), 1))
    mask[scene.layer >= _LAYER_BUILDING] = 0  # roofs and crowns are lit from above
    return mask.astype(np.float32)


def _smooth_noise(rng: np.random.Generator, height: int, width: int, cell: float) -> np.ndarray:
    """Zero-mean, unit-ish std noise (H, W) float32 with correlation length ~``cell`` px."""
    gh, gw = max(int(height / cell) + 2, 2), max(int(width / cell) + 2, 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)


def _texture(
    rng: np.random.Generator, scene: _Scene, p: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Relative albedo variation, fine (visible only) and moisture-driven (shared): (H, W) each.

    The shared part stands for soil moisture and canopy density: wetter or denser patches are
    darker in the visible and, through evaporation, cooler by day (warmer at night).
    """
    h, w = scene.parcel.shape
    tex = _TEX[p["material"]][scene.parcel]
    fine = tex[..., 0] * rng.standard_normal((h, w)).astype(np.float32)
    shared = tex[..., 1] * _smooth_noise(rng, h, w, 8.0) + tex[..., 2] * _smooth_noise(
        rng, h, w, 60.0
    )
    return fine, shared


def _render_visible(
    rng: np.random.Generator,
    scene: _Scene,
    p: dict[str, np.ndarray],
    sun: np.ndarray,
    haze: float,
    fine: np.ndarray,
    shared: np.ndarray,
) -> np.ndarray:
    """Visible image (H, W) float32 in [0, 1]."""
    h, w = scene.parcel.shape
    noise = fine + shared
    rows = scene.rows
    soil = p["soil_albedo"][scene.parcel]
    base = p["albedo"][scene.parcel]
    stripes = np.where(rows < 0, base * (1.0 - rows), base)  # mowing stripes brighten
    albedo = np.where(rows > 0, base * (1.0 - rows) + soil * rows, stripes) * (1.0 + noise)
    albedo = np.clip(albedo, 0.01, 1.0)

    shadow = cv2.GaussianBlur(_shadow_mask(scene, sun), (0, 0), 0.8)
    incidence = np.clip(p["normal"] @ sun, 0.0, None)[scene.parcel]
    direct = _sun_irradiance(sun[2]) * incidence * (1.0 - shadow)
    sky = _sky_irradiance(sun[2]) * (1.0 - 0.1 * shadow)
    radiance = albedo * (direct + sky)

    gain = min(0.20 / float(radiance.mean()), 40.0)  # auto-exposure with a maximum gain
    signal = radiance * gain
    noise_std = np.sqrt(0.0002 * signal + (0.0006 * gain) ** 2)
    signal = signal + noise_std * rng.standard_normal((h, w)).astype(np.float32)
    image = np.clip(signal, 0.0, 1.0) ** (1.0 / 2.2)
    airlight = min(1.8 * float(image.mean()), 0.85)
    image = (1.0 - haze) * image + haze * airlight
    image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), 0.5)
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def _render_thermal(
    rng: np.random.Generator,
    scene: _Scene,
    p: dict[str, np.ndarray],
    hour: float,
    heading: float,
    shared: np.ndarray,
) -> np.ndarray:
    """Thermal image (H, W) float32 in [0, 1] after 1-99 percentile normalisation."""
    h, w = scene.parcel.shape
    t_air = _air_temperature(hour)
    night = float(np.clip(1.0 - sun_vector(hour - 2.0, heading)[2] / 0.25, 0.0, 1.0))

    # solar load per parcel, each material with its own thermal lag
    lag = _LAG_H[p["material"]]
    suns = sun_vector(hour - lag, heading)  # (P, 3)
    load = np.clip(np.einsum("pk,pk->p", p["normal"], suns), 0.0, None) * _sun_irradiance(
        suns[:, 2]
    )
    heat = _HEAT_A[p["material"]] * load
    # brighter (drier, sparser) parcels of a natural material heat more by day; paved ones less
    bright = p["albedo_z"] * _MOISTURE_COUPLING[p["material"]]
    offset = p["temp_offset"] + bright * (_PARCEL_DAY_K * load - _PARCEL_NIGHT_K * night)
    temp = t_air + heat + _NIGHT_N[p["material"]] * night + offset
    soil_temp = t_air + _HEAT_A[SOIL] * load + _NIGHT_N[SOIL] * night + offset

    rows = np.clip(scene.rows, 0.0, None)
    surface = temp[scene.parcel] * (1.0 - rows) + soil_temp[scene.parcel] * rows
    # shadows cool the ground; the shadow of an earlier sun position persists (thermal lag)
    shade_now = _shadow_mask(scene, sun_vector(hour - 0.2, heading))
    shade_past = _shadow_mask(scene, sun_vector(hour - 1.5, heading))
    shade = np.maximum(0.75 * shade_now, 0.4 * shade_past)
    surface -= heat[scene.parcel] * shade
    coupling = _MOISTURE_COUPLING[p["material"]][scene.parcel]
    surface += coupling * shared * (_SHARED_DAY * heat[scene.parcel] - _SHARED_NIGHT_K * night)
    surface += _smooth_noise(rng, h, w, 40.0) * _INDEPENDENT_K

    emissivity = _EMISSIVITY[p["material"]][scene.parcel]
    t_sky = t_air - 25.0
    apparent = (emissivity * surface + (1.0 - emissivity) * t_sky).astype(np.float32)
    apparent = cv2.GaussianBlur(apparent, (0, 0), _HEAT_DIFFUSION_SIGMA)

    # sensor of lower resolution: optics, sampling, noise, all at sensor resolution
    sh, sw = int(round(h / _THERMAL_DOWNSAMPLE)), int(round(w / _THERMAL_DOWNSAMPLE))
    sensor = cv2.resize(apparent, (sw, sh), interpolation=cv2.INTER_AREA)
    sensor = cv2.GaussianBlur(sensor, (0, 0), _THERMAL_PSF_SIGMA)
    yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float32)
    r2 = ((xx - sw / 2) / (sw / 2)) ** 2 + ((yy - sh / 2) / (sh / 2)) ** 2
    gradient = rng.normal(0, 0.8) * (xx / sw - 0.5) + rng.normal(0, 0.8) * (yy / sh - 0.5)
    sensor = sensor - _VIGNETTE * rng.uniform(0.5, 1.5) * r2 + gradient
    sensor = (
        sensor
        + _FPN_COLUMN * rng.standard_normal((1, sw))
        + _FPN_ROW * rng.standard_normal((sh, 1))
    )
    sensor = sensor + _NETD * rng.standard_normal((sh, sw))
    image = cv2.resize(sensor.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)

    lo, hi = np.percentile(image, [1.0, 99.0])
    return np.clip((image - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)


def _parcel_arrays(scene: _Scene) -> dict[str, np.ndarray]:
    material = np.asarray(scene.material, np.int64)
    soil_albedo = np.where(np.isin(material, [CROP_GREEN, CROP_DRY]), np.mean(_ALBEDO[SOIL]), 0.0)
    return {
        "material": material,
        "albedo": np.asarray(scene.albedo, np.float32),
        "albedo_z": (np.asarray(scene.albedo) - _ALBEDO[material].mean(1))
        / np.ptp(_ALBEDO[material], axis=1),
        "soil_albedo": soil_albedo.astype(np.float32),
        "temp_offset": np.asarray(scene.temp_offset, np.float64),
        "normal": np.asarray(scene.normal, np.float64),
    }


def _structure(image: np.ndarray) -> np.ndarray:
    """Two-dimensional structure (H, W) float32: min eigenvalue of the structure tensor of the
    slightly smoothed image (so pixel noise of dark images does not count as structure)."""
    return cv2.cornerMinEigenVal(cv2.GaussianBlur(image, (0, 0), 1.2), blockSize=7, ksize=3)


def _select_keypoints(
    scene: _Scene, optical: np.ndarray, thermal: np.ndarray, margin: int = 8
) -> np.ndarray:
    """Candidate corners inside the margin, unoccluded, and corner-like in both spectra.

    Returns (N, 2) int64 (row, col).
    """
    h, w = optical.shape
    if not scene.corners:
        return np.zeros((0, 2), np.int64)
    cand = np.asarray(scene.corners, np.float64)
    cols, rows_, layer = (
        np.round(cand[:, 0]).astype(np.int64),
        np.round(cand[:, 1]).astype(np.int64),
        cand[:, 2],
    )
    inside = (cols >= margin) & (cols < w - margin) & (rows_ >= margin) & (rows_ < h - margin)
    cols, rows_, layer = cols[inside], rows_[inside], layer[inside]
    cover = cv2.dilate(scene.layer, np.ones((3, 3), np.uint8))[rows_, cols]
    keep = cover <= layer
    # the peak structure within 2 px: labels may sit a pixel off the rendered corner
    kernel = np.ones((5, 5), np.uint8)
    s_opt = cv2.dilate(_structure(optical), kernel)[rows_, cols]
    s_thr = cv2.dilate(_structure(thermal), kernel)[rows_, cols]
    keep &= (s_opt > _MIN_STRUCTURE_OPTICAL) & (s_thr > _MIN_STRUCTURE_THERMAL)
    points = np.stack([rows_[keep], cols[keep]], axis=1)
    return _dedupe(points, 4)


_MIN_STRUCTURE_OPTICAL = 1e-4
_MIN_STRUCTURE_THERMAL = 6e-5


def _dedupe(points: np.ndarray, radius: int) -> np.ndarray:
    """Drop points within ``radius`` px of an earlier one; (N, 2) -> (M, 2) int64."""
    if len(points) == 0:
        return points.astype(np.int64).reshape(0, 2)
    d = np.abs(points[:, None, :] - points[None, :, :]).max(-1)
    earlier = np.tril(d <= radius, k=-1).any(1)
    return points[~earlier].astype(np.int64)


def render_pair(
    seed: int, flight: FlightConditions, height: int = 512, width: int = 640
) -> RenderedPair:
    """Render one aligned visible/thermal pair of a new random scene.

    The geometry depends on ``seed`` only; ``flight`` sets the time of day and haze, so the same
    seed under another flight shows the same place at another time. Deterministic: the same
    arguments give bit-identical arrays.
    """
    if height < 32 or width < 32:
        raise ValueError(
            f"render_pair: image size {height}x{width} too small (need at least 32x32)"
        )
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        rng = np.random.default_rng(seed)
        scene = _build_scene(rng, height, width)
        heading = float(rng.uniform(0, 2 * np.pi))
        p = _parcel_arrays(scene)
        fine, shared = _texture(rng, scene, p)
        optical = _render_visible(
            rng, scene, p, sun_vector(flight.hour, heading), flight.haze, fine, shared
        )
        thermal = _render_thermal(rng, scene, p, flight.hour, heading, shared)
        keypoints = _select_keypoints(scene, optical, thermal)
    finally:
        cv2.setNumThreads(threads)
    return RenderedPair(optical=optical, thermal=thermal, keypoints=keypoints)


def pair_seed(seed: int, flight_name: str, index: int) -> int:
    """Seed of pair ``index`` of a flight from (seed, name, index) via SeedSequence.

    Unlike the salted ``hash()``, this is the same in every process.
    """
    name = list(flight_name.encode("utf-8"))
    state = np.random.SeedSequence([seed, index, len(name), *name]).generate_state(2, np.uint32)
    return int(state[0]) << 32 | int(state[1])


def iter_flight(
    seed: int, flight: FlightConditions, height: int, width: int
) -> Iterator[tuple[str, RenderedPair]]:
    """Yield ``(f"{flight.name}_{i:05d}", pair)`` for each pair of the flight; each pair is
    reproducible on its own, independent of generation order."""
    for i in range(flight.pairs):
        yield (
            f"{flight.name}_{i:05d}",
            render_pair(pair_seed(seed, flight.name, i), flight, height, width),
        )
