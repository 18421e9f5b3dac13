"""Random homographies for training pairs, and warping images with them (points:
``xspec.geometry``).

Conventions: pixel coordinates (x, y) with integer values at pixel centres, as in OpenCV, so an
image of shape (H, W) covers the area [-0.5, W - 0.5] x [-0.5, H - 0.5]. A homography ``H``
maps SOURCE pixels to TARGET pixels: ``x_t ~ H @ (x_s, y_s, 1)``, the convention of
``cv2.warpPerspective`` (which samples the source at ``H^-1`` of each target pixel).

All arrays are numpy; homographies are float64 and normalised to ``H[2, 2] == 1``.
"""

from __future__ import annotations

from collections.abc import Callable
from statistics import NormalDist

import cv2
import numpy as np

from xspec.geometry import transform_points_np, unit_to_pixels_np
from xspec.params import HomographyParams

# Corners of the unit square, (x, y): top-left, bottom-left, bottom-right, top-right (the order
# SuperPoint and MultiPoint perturb them in: indices 0, 1 form the left edge, 2, 3 the right).
_UNIT_CORNERS = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
_EPS = 1e-9


def _inside_unit(points: np.ndarray) -> np.ndarray:
    """Whether each of a stack of quadrilaterals (..., 4, 2) lies in the unit square."""
    return ((points >= -_EPS) & (points <= 1.0 + _EPS)).all(axis=(-1, -2))


def _draw(rng: np.random.Generator, lo: float, hi: float, amplitude: float, normal: bool) -> float:
    """One draw in [lo, hi] (lo <= 0 <= hi, within +-amplitude): uniform, or a normal of std
    amplitude / 2 restricted to [lo, hi] (inverse-CDF sampling, so no rejection loop)."""
    if hi - lo <= _EPS:
        return 0.5 * (lo + hi)
    if not normal:
        return float(rng.uniform(lo, hi))
    dist = NormalDist(0.0, 0.5 * amplitude)
    u = rng.uniform(dist.cdf(lo), dist.cdf(hi))
    return float(np.clip(dist.inv_cdf(min(max(u, 1e-12), 1.0 - 1e-12)), lo, hi))


def _perspective(patch: np.ndarray, rng: np.random.Generator, cfg: HomographyParams) -> np.ndarray:
    """Shift the left and right edges in x and tilt them in opposite directions in y."""
    amp = cfg.perspective
    lo_x, hi_x = np.full(2, -amp), np.full(2, amp)  # left edge, right edge
    lo_y, hi_y = -amp, amp
    if not cfg.allow_artifacts:
        # Keep every displaced corner inside: bounds from the corners each draw moves.
        x, y = patch[:, 0], patch[:, 1]
        for edge, idx in enumerate(([0, 1], [2, 3])):
            lo_x[edge] = max(lo_x[edge], -x[idx].min())
            hi_x[edge] = min(hi_x[edge], 1.0 - x[idx].max())
        # +d moves corners 0 and 2 in y, -d moves corners 1 and 3.
        lo_y = max(lo_y, -y[[0, 2]].min(), y[[1, 3]].max() - 1.0)
        hi_y = min(hi_y, 1.0 - y[[0, 2]].max(), y[[1, 3]].min())
    d = _draw(rng, lo_y, hi_y, amp, cfg.truncated_normal)
    left = _draw(rng, lo_x[0], hi_x[0], amp, cfg.truncated_normal)
    right = _draw(rng, lo_x[1], hi_x[1], amp, cfg.truncated_normal)
    return patch + np.array([[left, d], [left, -d], [right, d], [right, -d]])


def _scale(patch: np.ndarray, rng: np.random.Generator, cfg: HomographyParams) -> np.ndarray:
    """Scale about the patch centre by one of several candidate scales."""
    amp = cfg.scaling
    scales = np.array(
        [1.0 + _draw(rng, -amp, amp, amp, cfg.truncated_normal) for _ in range(cfg.n_scales)]
    )
    centre = patch.mean(axis=0)
    candidates = (patch - centre)[None] * scales[:, None, None] + centre
    return _pick(candidates, patch, rng, cfg.allow_artifacts)


def _rotate(patch: np.ndarray, rng: np.random.Generator, cfg: HomographyParams) -> np.ndarray:
    """Rotate about the patch centre, in normalised coordinates (as SuperPoint and MultiPoint:
    on a non-square image this is a rotation combined with an anisotropic stretch)."""
    angles = rng.uniform(-cfg.rotation, cfg.rotation, cfg.n_angles)
    cos, sin = np.cos(angles), np.sin(angles)
    rot = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)  # (n, 2, 2)
    centre = patch.mean(axis=0)
    candidates = np.einsum("nij,kj->nki", rot, patch - centre) + centre
    return _pick(candidates, patch, rng, cfg.allow_artifacts)


def _pick(
    candidates: np.ndarray, unchanged: np.ndarray, rng: np.random.Generator, allow: bool
) -> np.ndarray:
    """One of the candidate patches (n, 4, 2): any, or one inside the image; the unchanged
    patch if none is inside."""
    if not allow:
        candidates = candidates[_inside_unit(candidates)]
        if len(candidates) == 0:
            return unchanged
    return candidates[rng.integers(len(candidates))]


def _translate(patch: np.ndarray, rng: np.random.Generator, cfg: HomographyParams) -> np.ndarray:
    """Translate within the margin the patch leaves in the image (plus the overflow)."""
    t_min, t_max = -patch.min(axis=0), 1.0 - patch.max(axis=0)
    if cfg.allow_artifacts:
        t_min, t_max = t_min - cfg.translation_overflow, t_max + cfg.translation_overflow
    # A patch larger than the image (artifacts allowed) has t_min > t_max: stay in between.
    lo, hi = np.minimum(t_min, t_max), np.maximum(t_min, t_max)
    return patch + rng.uniform(lo, hi)


_Step = Callable[[np.ndarray, np.random.Generator, HomographyParams], np.ndarray]


def sample_patch(rng: np.random.Generator, config: HomographyParams | None = None) -> np.ndarray:
    """Sample the perturbed patch of :func:`sample_homography`, in normalised coordinates.

    Starts from the centred patch of side ``patch_ratio`` and applies the perspective
    displacement, scaling, translation and rotation in a random order.

    Args:
        rng: the source of all random draws.
        config: the sampling parameters (None: the defaults, MultiPoint's).

    Returns:
        (4, 2) float64 patch corners (x / W, y / H): top-left, bottom-left, bottom-right,
        top-right of the image they map to.
    """
    config = HomographyParams() if config is None else config
    margin = 0.5 * (1.0 - config.patch_ratio)
    patch = margin + config.patch_ratio * _UNIT_CORNERS
    steps: list[_Step] = [_perspective, _scale, _rotate]
    if config.translation:
        steps.append(_translate)
    for i in rng.permutation(len(steps)):
        patch = steps[i](patch, rng, config)
    return patch


def homography_from_points(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The homography that maps four points exactly onto four others (direct solve, float64).

    Args:
        src: (4, 2) points (x, y), no three collinear.
        dst: (4, 2) their images.

    Returns:
        (3, 3) float64 ``H`` with ``dst ~ H @ src`` and ``H[2, 2] == 1``.
    """
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(src, dst, strict=True)):
        a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]
        a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]
        b[2 * i], b[2 * i + 1] = u, v
    return np.append(np.linalg.solve(a, b), 1.0).reshape(3, 3)


def sample_homography(
    rng: np.random.Generator,
    height: int,
    width: int,
    config: HomographyParams | None = None,
) -> np.ndarray:
    """Sample a random homography as MultiPoint / SuperPoint do, source to target pixels.

    A patch is sampled in the source image (:func:`sample_patch`: the centred patch of side
    ``patch_ratio``, perturbed by perspective, scaling, translation and rotation in random
    order). ``H`` maps the patch's corners onto the corners of the whole target image, so the
    target is the patch seen head-on: ``H^-1`` maps the target's corners to the patch corners
    in the source. With ``config.invert`` it is the other way round (see
    :class:`~xspec.params.HomographyParams`). With no perturbation ``H`` is the zoom by
    ``1 / patch_ratio`` about the image centre ``((W - 1) / 2, (H - 1) / 2)``.

    Args:
        rng: the source of all random draws (the same state gives the same ``H``).
        height: image height H in pixels, the same for source and target.
        width: image width W in pixels.
        config: the sampling parameters (None: the defaults, MultiPoint's).

    Returns:
        (3, 3) float64 homography, source pixels to target pixels, ``H[2, 2] == 1``.
    """
    config = HomographyParams() if config is None else config
    patch = unit_to_pixels_np(sample_patch(rng, config), (height, width))
    image = unit_to_pixels_np(_UNIT_CORNERS, (height, width))
    if config.invert:
        return homography_from_points(image, patch)
    return homography_from_points(patch, image)


def points_inside(points: np.ndarray, shape: tuple[int, int], margin: float = 0.0) -> np.ndarray:
    """Whether points lie in the image area, i.e. round to one of its pixels.

    A point is inside when ``-0.5 + margin <= x < W - 0.5 - margin`` and likewise in y: with
    ``margin = 0`` exactly the points whose nearest pixel (``floor(x + 0.5)``) is in the image.

    Args:
        points: (N, 2) pixel coordinates (x, y).
        shape: image (H, W).
        margin: distance in pixels to keep from the image border.

    Returns:
        (N,) bool; False for non-finite points.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    size = np.array(shape[::-1], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = (points >= margin - 0.5) & (points < size - 0.5 - margin)
    return ok.all(axis=1)


def warp_pixels(
    image: np.ndarray, H: np.ndarray, out_shape: tuple[int, int], *, border_reflect: bool = True
) -> np.ndarray:
    """:func:`warp_image`'s (H, W) float32 target image alone, without its valid mask (whose
    float64 inverse mapping of every pixel costs some 40 times the warp at 512 x 640)."""
    h, w = out_shape
    border = cv2.BORDER_REFLECT_101 if border_reflect else cv2.BORDER_CONSTANT
    return cv2.warpPerspective(
        np.asarray(image, dtype=np.float32), H, (w, h), flags=cv2.INTER_LINEAR, borderMode=border
    )


def warp_image(
    image: np.ndarray,
    H: np.ndarray,
    out_shape: tuple[int, int],
    *,
    border_reflect: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Warp an image by a homography (bilinear), with the mask of valid target pixels.

    Args:
        image: (h, w) source image.
        H: (3, 3) homography, source pixels to target pixels.
        out_shape: target (H, W).
        border_reflect: fill target pixels from outside the source by reflection (MultiPoint's
            choice, no artificial edges for the network to latch on) instead of zeros.

    Returns:
        (H, W) float32 target image and (H, W) bool valid mask: True where the target pixel's
        centre maps (by ``H^-1``) into the source image area, i.e. onto a source pixel.
    """
    h, w = out_shape
    warped = warp_pixels(image, H, out_shape, border_reflect=border_reflect)
    ys, xs = np.mgrid[0:h, 0:w]
    grid = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    inverse = np.linalg.inv(H)
    homogeneous_w = grid @ inverse[2, :2] + inverse[2, 2]
    inside = points_inside(transform_points_np(inverse, grid), image.shape[:2])
    valid = inside & (homogeneous_w > 0)
    return warped, valid.reshape(h, w)
