"""One aligned visible/thermal pair of a new random scene, and the pairs of a flight."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from xspec.data.synthetic.flight import FlightConditions, pair_seed
from xspec.data.synthetic.labels import select_keypoints
from xspec.data.synthetic.layout import build_scene, parcel_arrays
from xspec.data.synthetic.sun import sun_vector
from xspec.data.synthetic.texture import albedo_texture
from xspec.data.synthetic.thermal import render_thermal
from xspec.data.synthetic.visible import render_visible


@dataclass(frozen=True)
class RenderedPair:
    """One aligned pair. ``optical``, ``thermal``: (H, W) float32 in [0, 1];
    ``keypoints``: (N, 2) int64 (row, col) corners present in both spectra."""

    optical: np.ndarray
    thermal: np.ndarray
    keypoints: np.ndarray


def render_pair(
    seed: int, flight: FlightConditions, height: int = 512, width: int = 640
) -> RenderedPair:
    """Render one aligned visible/thermal pair of a new random scene.

    The geometry depends on ``seed`` only; ``flight`` sets the time of day and haze, so the same
    seed under another flight shows the same place at another time. Deterministic: the same
    arguments give bit-identical arrays, on every machine (the renderer's arithmetic is
    :mod:`~xspec.data.synthetic.exact`'s; OpenCV only draws the geometry and takes maxima,
    integer and order-free operations that no CPU dispatch can change).
    """
    if height < 32 or width < 32:
        raise ValueError(
            f"render_pair: image size {height}x{width} too small (need at least 32x32)"
        )
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        # one generator for everything: the order of the steps below is part of the dataset
        rng = np.random.default_rng(seed)
        scene = build_scene(rng, height, width)
        heading = float(rng.uniform(0, 2 * np.pi))
        parcels = parcel_arrays(scene)
        fine, shared = albedo_texture(rng, scene, parcels)
        sun = sun_vector(flight.hour, heading)
        optical = render_visible(rng, scene, parcels, sun, flight.haze, fine, shared)
        thermal = render_thermal(rng, scene, parcels, flight.hour, heading, shared)
        keypoints = select_keypoints(scene, optical, thermal)
    finally:
        cv2.setNumThreads(threads)
    return RenderedPair(optical=optical, thermal=thermal, keypoints=keypoints)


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
