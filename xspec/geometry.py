"""The one place that applies, normalises and inverts homographies and defines the image corners.

Conventions (see DESIGN.md): points are (x, y) pixels with integer coordinates at pixel centres,
so an (H, W) image covers [-0.5, W - 0.5] x [-0.5, H - 0.5]; a homography maps SOURCE pixels to
TARGET pixels, x_t ~ H (x_s, y_s, 1). Normalised coordinates are those of ``grid_sample`` with
``align_corners=False``: x_n = (2x + 1) / W - 1, so the image's outer corners are (+-1, +-1).
Shapes: B batch (or K hypotheses), N points. The torch functions are differentiable; the ``_np``
functions are their numpy twins for the OpenCV side (evaluation, data sampling), float64.

The edge-case rule, one for every division here (homogeneous w, a determinant, H[2, 2]): a
divisor x with |x| < eps is replaced by +-eps, with the sign of x (+ for x = 0), so values and
gradients stay finite for every finite input, and exact results are unchanged wherever
|x| >= eps. With eps = 0 the division is exact: a point mapped to w = 0 comes back as inf or nan,
for callers that test for non-finite results (RANSAC scoring, ACE, the numpy twins). The eps
of each call site is its own parameter: 1e-12 px for pixel points (pipelines), 1e-8 in
normalised coordinates (task losses, normalisation, inverses).

kornia is used where it gives the same bits as the code the study's committed numbers came
from: the homogeneous lift (``convert_points_to_homogeneous``) and the normalisation matrix
(``normal_transform_pixel``). Where it does not, the function says why in one line.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

# kornia is imported where it is called: the import takes ~0.2 s, which a stage then pays at
# its first call, not at start-up.

# --- corners -------------------------------------------------------------------------------


def image_corners(
    image_size: tuple[int, int],
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """(4, 2) (x, y) centres of the four corner pixels of an (H, W) image: top-left, top-right,
    bottom-right, bottom-left (clockwise on screen, y down). The corners of the ACE."""
    h, w = image_size
    corners = [[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]]
    return torch.tensor(corners, dtype=dtype, device=device)


def normalized_corners(
    dtype: torch.dtype | None = None, device: torch.device | str | None = None
) -> Tensor:
    """(4, 2) the image's outer corners in normalised coordinates, (+-1, +-1), in the order of
    :func:`image_corners` (these are the pixel *edges*, not the corner pixels' centres)."""
    corners = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
    return torch.tensor(corners, dtype=dtype, device=device)


def image_corners_np(image_size: tuple[int, int]) -> np.ndarray:
    """(4, 2) float64 numpy twin of :func:`image_corners`."""
    h, w = image_size
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)


# --- applying ------------------------------------------------------------------------------


def _safe_divisor(x: Tensor, eps: float) -> Tensor:
    """x with magnitudes below eps replaced by +-eps (the sign of x, + for 0); x if eps <= 0."""
    if eps <= 0.0:
        return x
    return torch.where(x.abs() < eps, torch.where(x < 0, -eps, eps), x)


def apply_homography(homography: Tensor, points: Tensor) -> Tensor:
    """Homogeneous images (x, y, 1) H^T of points, before the division by w.

    Args:
        homography: (B, 3, 3), or (3, 3) for all points.
        points: (B, N, 2), or (N, 2) shared by all B homographies.

    Returns:
        (B, N, 3) (or (N, 3)). Shared points under several homographies are one (3B, 3) x (3, N)
        product (the RANSAC's scoring layout, returned as a transposed view); otherwise the
        batched product of (x, y, 1) with H^T.
    """
    from kornia.geometry.conversions import convert_points_to_homogeneous

    lifted = convert_points_to_homogeneous(points)
    if points.ndim == 2 and homography.ndim == 3:
        k = homography.shape[0]
        mapped = homography.reshape(3 * k, 3) @ lifted.T
        return mapped.reshape(k, 3, -1).transpose(1, 2)
    return lifted @ homography.transpose(-1, -2)


def from_homogeneous(points: Tensor, eps: float = 1e-12) -> Tensor:
    """(..., 3) homogeneous points -> (..., 2), divided by w under the module's rule.

    Own, not kornia's ``convert_points_from_homogeneous``: that one multiplies by 1 / w (other
    bits) and returns points with |w| <= eps undivided.
    """
    return points[..., :2] / _safe_divisor(points[..., 2:], eps)


def transform_points(
    homography: Tensor, points: Tensor, eps: float = 1e-12, *, split: bool = False
) -> Tensor:
    """Apply homographies to points: (B, 3, 3), (B, N, 2) -> (B, N, 2).

    Own, not kornia's ``transform_points``, which divides as :func:`from_homogeneous` says.

    Args:
        homography: (B, 3, 3), or (3, 3).
        points: (B, N, 2), or (N, 2) (shared, see :func:`apply_homography`).
        eps: the smallest |w| (the module's rule); 0 divides exactly.
        split: compute A p + t and w = h_20 x + h_21 y + h_22 separately, the rounding order of
            the task losses (it differs from the single product in the last bits, and the
            fine-tuned weights depend on it); (B, 3, 3) and (B, N, 2) only.

    Returns:
        (B, N, 2) (x, y) in the target frame; finite for finite inputs when eps > 0.
    """
    if split:
        mapped = points @ homography[:, :2, :2].transpose(1, 2) + homography[:, None, :2, 2]
        w = (points * homography[:, None, 2, :2]).sum(dim=-1, keepdim=True)
        w = w + homography[:, None, 2:, 2]
        return mapped / _safe_divisor(w, eps)
    return from_homogeneous(apply_homography(homography, points), eps)


def transform_points_np(homography: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Numpy twin of :func:`transform_points` with eps = 0 (exact division).

    Args:
        homography: (3, 3).
        points: (N, 2) pixel (x, y), or anything that reshapes to it.

    Returns:
        (N, 2) float64; a point mapped to infinity comes back as inf or nan.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    homogeneous = points @ homography[:, :2].T + homography[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return homogeneous[:, :2] / homogeneous[:, 2:]


# --- normalising ---------------------------------------------------------------------------


def normalization_matrix(image_size: tuple[int, int], like: Tensor) -> Tensor:
    """(3, 3) T with T (x, y, 1) = ((2x + 1) / W - 1, (2y + 1) / H - 1, 1), in the dtype and on
    the device of ``like`` (kornia's ``normal_transform_pixel`` with ``align_corners=False``)."""
    from kornia.geometry.conversions import normal_transform_pixel

    height, width = image_size
    return normal_transform_pixel(
        height, width, device=like.device, dtype=like.dtype, align_corners=False
    )[0]


def normalize_points(points: Tensor, image_size: tuple[int, int]) -> Tensor:
    """(..., 2) (x, y) pixels of an (H, W) image -> (..., 2) normalised: (2x + 1) / W - 1.

    Own: kornia's ``normalize_pixel_coordinates`` is corner-aligned (align_corners=True) only.
    """
    height, width = image_size
    scale = points.new_tensor([2.0 / width, 2.0 / height])
    return points * scale + (scale / 2 - 1)


def normalize_homography(homography: Tensor, image_size: tuple[int, int]) -> Tensor:
    """Pixel homography (B, 3, 3) -> the same map in normalised coordinates, H_n = T H T^-1,
    scaled so that H_n[2, 2] = 1 (H_n[2, 2] kept at least 1e-8 in magnitude, the module's rule).

    Own: kornia's ``normalize_homography`` inverts T by an adjugate and rounds differently.
    """
    t = normalization_matrix(image_size, homography)
    h, w = image_size
    t_inv = t.new_tensor([[w / 2.0, 0.0, (w - 1) / 2.0], [0.0, h / 2.0, (h - 1) / 2.0], [0, 0, 1]])
    normalised = t @ homography @ t_inv
    return normalised / _safe_divisor(normalised[:, 2:, 2:], 1e-8)


def unit_to_pixels_np(points: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Unit coordinates (x / W, y / H; 0 and 1 at the image's outer edges) -> pixels.

    Args:
        points: (N, 2) unit (x / W, y / H).
        image_size: (H, W).

    Returns:
        (N, 2) float64 pixel (x, y): 0 maps to -0.5, 1 to W - 0.5 (H - 0.5 in y).
    """
    height, width = image_size
    return points * np.array([width, height], dtype=np.float64) - 0.5


# --- inverting -----------------------------------------------------------------------------


def safe_inverse(matrix: Tensor, eps: float = 1e-8) -> Tensor:
    """Inverse of (B, 3, 3) matrices as adjugate / determinant, the determinant kept at least
    ``eps`` in magnitude (the module's rule): exact for invertible matrices, finite values and
    gradients for singular ones (``torch.linalg.inv`` raises or gives inf there)."""
    c0, c1, c2 = matrix.unbind(dim=-1)  # columns
    rows = torch.stack(
        [torch.linalg.cross(c1, c2), torch.linalg.cross(c2, c0), torch.linalg.cross(c0, c1)],
        dim=-2,
    )
    det = (c0 * rows[..., 0, :]).sum(dim=-1)
    return rows / _safe_divisor(det, eps)[..., None, None]


# --- the registration error ----------------------------------------------------------------


def mean_corner_error(
    estimate: Tensor, truth: Tensor, image_size: tuple[int, int], ok: Tensor | None = None
) -> Tensor:
    """ACE: mean over the four image corners c of ||c - H_est^-1 H_true c|| in pixels.

    Computed in float64 by a solve (no explicit inverse) and an exact division (eps = 0): a
    corner sent to infinity gives a non-finite error, which scores +inf.

    Args:
        estimate, truth: (B, 3, 3) source -> target homographies; ``estimate`` invertible
            (failures are recorded by ``ok``, e.g. with the identity in their place).
        image_size: (H, W) of the source image.
        ok: (B,) bool; a failed estimate scores +inf (a recorded failure, never dropped).

    Returns:
        (B,) float64.
    """
    from kornia.geometry.conversions import convert_points_to_homogeneous

    est, gt = estimate.double(), truth.double()
    corners = image_corners(image_size, dtype=est.dtype, device=est.device)
    homogeneous = convert_points_to_homogeneous(corners)  # (4, 3)
    round_trip = torch.linalg.solve(est, gt @ homogeneous.T)  # (B, 3, 4)
    back = round_trip[:, :2] / round_trip[:, 2:]
    err = (back.transpose(1, 2) - corners).norm(dim=-1).mean(-1)
    bad = ~torch.isfinite(err)
    if ok is not None:
        bad = bad | ~ok.to(torch.bool)
    return torch.where(bad, torch.full_like(err, torch.inf), err)


def mean_corner_error_np(
    estimate: np.ndarray | None, truth: np.ndarray, image_size: tuple[int, int]
) -> float:
    """Numpy twin of :func:`mean_corner_error` for one pair of OpenCV estimates.

    Its own failure rule, for ``cv2.findHomography`` results: a missing (None), non-finite or
    near-singular (|det| < 1e-12) estimate, or a corner mapped to |w| < 1e-12, scores +inf. It
    inverts H_est explicitly, so finite values differ from :func:`mean_corner_error` in the
    last bits.

    Args:
        estimate: (3, 3) source -> target, or None.
        truth: (3, 3) source -> target.
        image_size: (H, W) of the source image.
    """
    if (
        estimate is None
        or not np.all(np.isfinite(estimate))
        or abs(np.linalg.det(estimate)) < 1e-12
    ):
        return float("inf")
    corners = np.c_[image_corners_np(image_size), np.ones(4)]
    back = corners @ (np.linalg.inv(estimate) @ truth).T
    if np.any(np.abs(back[:, 2]) < 1e-12):
        return float("inf")
    back = back[:, :2] / back[:, 2:]
    return float(np.linalg.norm(back - corners[:, :2], axis=1).mean())
