"""Plane geometry of the scene layout, in image coordinates (x right, y down, pixels)."""

from __future__ import annotations

import numpy as np

from xspec.data.synthetic import exact


def rot(theta: float) -> np.ndarray:
    """Rotation matrix (2, 2) by ``theta`` radians (the layout rotates points with
    :func:`~xspec.data.synthetic.exact.rotate`, the same map without BLAS)."""
    c, s = float(exact.cos(theta)), float(exact.sin(theta))
    return np.array([[c, -s], [s, c]])


def box(centre: np.ndarray, size: np.ndarray, theta: float) -> np.ndarray:
    """Rectangle of ``size`` (2,) (w, h) around ``centre`` (2,), rotated by ``theta``: (4, 2)."""
    half = size / 2
    local = np.array(
        [[-half[0], -half[1]], [half[0], -half[1]], [half[0], half[1]], [-half[0], half[1]]]
    )
    return centre + exact.rotate(local, theta)


def cuts(rng: np.random.Generator, extent: float, lo: float, hi: float) -> np.ndarray:
    """Random cut positions (K,) covering [-extent, extent] with gaps in [lo, hi]."""
    gaps = rng.uniform(lo, hi, size=int(2 * extent / lo) + 2)
    positions = -extent + np.concatenate([[0.0], np.cumsum(gaps)])
    return positions[: np.searchsorted(positions, extent) + 1]


def polyline(rng: np.random.Generator, height: int, width: int, bends: int) -> np.ndarray:
    """A gently bending line crossing the image, (bends + 2, 2) float (x, y)."""
    centre = np.array([width, height]) * rng.uniform(0.2, 0.8, 2)
    direction = rng.uniform(0, 2 * np.pi)
    length = exact.norm2(np.array([height, width])) * 1.4
    ts = np.linspace(-0.5, 0.5, bends + 2) * length
    d = np.array([float(exact.cos(direction)), float(exact.sin(direction))])
    n = np.array([-d[1], d[0]])
    offsets = np.concatenate([[0.0], rng.normal(0, 25, bends), [0.0]])
    return centre + ts[:, None] * d + offsets[:, None] * n


def segment_intersections(a: np.ndarray, b: np.ndarray) -> np.ndarray:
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
