"""Fields: a rotated, jittered grid of parcels with crop rows, furrows or mowing stripes."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact
from xspec.data.synthetic.layout.geometry import cuts
from xspec.data.synthetic.layout.scene import LAYER_GROUND, Scene
from xspec.data.synthetic.materials import FIELD_MATERIALS, MaterialId


def fields(rng: np.random.Generator, scene: Scene, height: int, width: int) -> list[np.ndarray]:
    """Rotated, jittered grid of fields with crop rows.

    Returns the grid's node lines, each (K, 2) (x, y), where tracks and hedges may run.
    """
    theta = rng.uniform(0, np.pi)
    centre = np.array([width / 2, height / 2]) + rng.uniform(-40, 40, 2)
    extent = 0.5 * exact.norm2(np.array([height, width])) + 60
    us = cuts(rng, extent, 70, 230)
    vs = cuts(rng, extent, 55, 200)
    uu, vv = np.meshgrid(us, vs)
    nodes = np.stack([uu, vv], -1) + rng.normal(0, 4.0, size=uu.shape + (2,))
    nodes = exact.rotate(nodes, theta) + centre  # (V, U, 2) image coordinates
    kinds = [material for material, _ in FIELD_MATERIALS]
    odds = [p for _, p in FIELD_MATERIALS]
    for j in range(len(vs) - 1):
        for i in range(len(us) - 1):
            quad = np.array([nodes[j, i], nodes[j, i + 1], nodes[j + 1, i + 1], nodes[j + 1, i]])
            lo, hi = quad.min(0), quad.max(0)
            if hi[0] < 0 or hi[1] < 0 or lo[0] >= width or lo[1] >= height:
                continue
            for part in split_field(rng, scene, quad):
                material = kinds[rng.choice(len(kinds), p=odds)]
                pid = scene.add_parcel(rng, material)
                scene.fill(part, pid, LAYER_GROUND)
                rows(rng, scene, part, pid, material, theta)
    for j in range(len(vs)):
        for i in range(len(us)):
            scene.corners.append((nodes[j, i, 0], nodes[j, i, 1], LAYER_GROUND))
    return [nodes[j] for j in range(len(vs))] + [nodes[:, i] for i in range(len(us))]


def split_field(rng: np.random.Generator, scene: Scene, quad: np.ndarray) -> list[np.ndarray]:
    """Split a field quad (4, 2) in two across a random pair of opposite edges, sometimes twice;
    the new T-junctions on the edges become corner candidates. Returns the parts, each (4, 2)."""
    if rng.uniform() > 0.55:
        return [quad]
    q = np.roll(quad, -int(rng.integers(0, 2)), axis=0)
    ta, tb = rng.uniform(0.25, 0.75, 2)
    a, b = q[0] + ta * (q[1] - q[0]), q[3] + tb * (q[2] - q[3])
    scene.corners.extend([(a[0], a[1], LAYER_GROUND), (b[0], b[1], LAYER_GROUND)])
    parts = [np.array([q[0], a, b, q[3]]), np.array([a, q[1], q[2], b])]
    if rng.uniform() < 0.3:
        k = int(rng.integers(0, 2))
        return parts[:k] + split_field(rng, scene, np.roll(parts[k], -1, axis=0)) + parts[k + 1 :]
    return parts


def rows(
    rng: np.random.Generator,
    scene: Scene,
    quad: np.ndarray,
    pid: int,
    material: MaterialId,
    theta: float,
) -> None:
    """Crop rows (or plough furrows, mowing stripes) inside one field quad (4, 2), into
    ``scene.rows``; ``theta`` is the direction of the field grid."""
    h, w = scene.rows.shape
    x0, y0 = np.clip(np.floor(quad.min(0)).astype(int), 0, [w, h])
    x1, y1 = np.clip(np.ceil(quad.max(0)).astype(int) + 1, 0, [w, h])
    if x1 <= x0 or y1 <= y0:
        return
    if material in (MaterialId.CROP_GREEN, MaterialId.CROP_DRY):
        spacing, duty, depth = rng.uniform(3.5, 9.0), rng.uniform(0.3, 0.6), rng.uniform(0.5, 1.0)
    elif material == MaterialId.SOIL:
        spacing, duty, depth = rng.uniform(3.0, 6.0), 0.5, rng.uniform(0.0, 0.4)
    else:  # grass: broad mowing stripes; they modulate the albedo only (handled via depth < 0)
        spacing, duty, depth = rng.uniform(14.0, 30.0), 0.5, -rng.uniform(0.0, 0.35)
    angle = theta + rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.03)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    phase = (xx * exact.cos(angle) + yy * exact.sin(angle)) / spacing + rng.uniform()
    profile = np.clip((np.abs((phase % 1.0) - 0.5) * 2.0 - (1.0 - duty)) / 0.15 + 0.5, 0.0, 1.0)
    inside = scene.parcel[y0:y1, x0:x1] == pid
    scene.rows[y0:y1, x0:x1][inside] = (depth * profile)[inside]
