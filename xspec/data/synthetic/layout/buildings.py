"""Farmyards, buildings and sheds: the shadow casters with the sharpest corners."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout.geometry import box
from xspec.data.synthetic.layout.scene import LAYER_BUILDING, LAYER_YARD, Scene
from xspec.data.synthetic.materials import MaterialId


def farmyards(rng: np.random.Generator, scene: Scene, height: int, width: int) -> None:
    """Concrete yards with a few buildings aligned to them, plus some isolated buildings."""
    for _ in range(int(rng.choice([1, 1, 2, 2, 3]))):
        centre = np.array([width, height]) * rng.uniform(0.1, 0.9, 2)
        theta = rng.uniform(0, np.pi)
        size = rng.uniform([70, 50], [170, 120])
        yard = box(centre, size, theta)
        scene.fill(yard, scene.add_parcel(rng, MaterialId.CONCRETE), LAYER_YARD)
        for x, y in yard:
            scene.corners.append((x, y, LAYER_YARD))
        for _ in range(int(rng.integers(2, 7))):
            offset = rng.uniform(-0.4, 0.4, 2) * size
            turn = rng.choice([0.0, np.pi / 2])
            building(rng, scene, centre + exact.rotate(offset, theta), theta + turn)
        for _ in range(int(rng.integers(2, 7))):
            offset = rng.uniform(-0.45, 0.45, 2) * size
            shed(rng, scene, centre + exact.rotate(offset, theta), theta + rng.normal(0, 0.1))
    for _ in range(int(rng.integers(3, 13))):
        centre = np.array([width, height]) * rng.uniform(0.05, 0.95, 2)
        shed(rng, scene, centre, rng.uniform(0, np.pi))
    for _ in range(int(rng.integers(1, 6))):
        centre = np.array([width, height]) * rng.uniform(0.05, 0.95, 2)
        building(rng, scene, centre, rng.uniform(0, np.pi))


def shed(rng: np.random.Generator, scene: Scene, centre: np.ndarray, theta: float) -> None:
    """A small flat-roofed shed, container or hay stack: a low box with 4 corners."""
    footprint = box(centre, rng.uniform([7, 5], [16, 10]), theta)
    scene.polygons.append((footprint, rng.uniform(2.5, 6.0)))
    material = MaterialId.ROOF_METAL if rng.uniform() < 0.5 else MaterialId.CONCRETE
    scene.fill(footprint, scene.add_parcel(rng, material), LAYER_BUILDING)
    for x, y in footprint:
        scene.corners.append((x, y, LAYER_BUILDING))


def building(rng: np.random.Generator, scene: Scene, centre: np.ndarray, theta: float) -> None:
    """A rectangular or L-shaped building, each wing with a pitched or flat roof."""
    size = rng.uniform([16, 12], [48, 30])
    wings = [(centre, size)]
    if rng.uniform() < 0.3:  # L-shape: a second wing at one end, perpendicular
        side = rng.choice([-1.0, 1.0])
        wing = np.array([rng.uniform(0.35, 0.6) * size[0], rng.uniform(1.2, 2.0) * size[1]])
        offset = np.array(
            [side * (size[0] - wing[0]) / 2, (wing[1] - size[1]) / 2 * rng.choice([-1.0, 1.0])]
        )
        wings.append((centre + exact.rotate(offset, theta), wing))
    height_px = rng.uniform(8, 22)
    metal = rng.uniform() < 0.3
    flat = rng.uniform() < 0.25
    material = MaterialId.ROOF_METAL if metal else MaterialId.ROOF_TILE
    footprints = []
    for c, s in wings:
        footprint = box(c, s, theta)
        footprints.append(footprint)
        scene.polygons.append((footprint, height_px))
        if flat:
            scene.fill(footprint, scene.add_parcel(rng, material), LAYER_BUILDING)
            continue
        for normal, half in _pitched_roof(rng, footprint, s, theta):
            scene.fill(half, scene.add_parcel(rng, material, normal), LAYER_BUILDING)
    # the outer corners of the union; the inner corner of an L is kept too (it is a corner)
    for footprint in footprints:
        for x, y in footprint:
            scene.corners.append((x, y, LAYER_BUILDING))


def _pitched_roof(
    rng: np.random.Generator, footprint: np.ndarray, size: np.ndarray, theta: float
) -> list[tuple[tuple[float, float, float], np.ndarray]]:
    """The two halves (4, 2) of a pitched roof over ``footprint`` (4, 2) of ``size`` (2,), ridge
    along the long axis, each with its tilted unit normal (3,)."""
    long_x = size[0] >= size[1]
    pitch = np.deg2rad(rng.uniform(25, 40))
    axis = exact.rotate(np.array([0.0, 1.0]) if long_x else np.array([1.0, 0.0]), theta)
    sin_p, cos_p = float(exact.sin(pitch)), float(exact.cos(pitch))
    a, b, c, d = footprint
    halves = [
        np.array([a, b, (b + c) / 2, (a + d) / 2]),
        np.array([(a + d) / 2, (b + c) / 2, c, d]),
    ]
    if not long_x:
        halves = [
            np.array([a, (a + b) / 2, (c + d) / 2, d]),
            np.array([(a + b) / 2, b, c, (c + d) / 2]),
        ]
    roof = []
    for sign, half in zip((-1.0, 1.0), halves, strict=True):
        normal = (sign * sin_p * axis[0], sign * sin_p * axis[1], cos_p)
        roof.append((normal, half))
    return roof
