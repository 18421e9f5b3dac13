"""Inlier scores and the weighted, Hartley-normalised DLT, batched and safely differentiable.

Shapes: B batch, N correspondences; points are (x, y) pixels; homographies (B, 3, 3) map source
points to destination points and are scaled so that H[2, 2] = 1.

The DLT is solved in float64 whatever the input dtype (the 9 x 9 systems are cheap) as the
eigenvector of the smallest eigenvalue of the weighted normal matrix A^T W A, with a custom
backward that only involves the gaps between that eigenvalue and the others, so equal larger
eigenvalues (symmetric point sets) cannot produce 0 / 0. Degenerate systems (too little weight,
fewer than four effective points, collinear or coincident points: a second eigenvalue near zero)
are detected before solving and replaced by a fixed well-conditioned system; degenerate
solutions (singular, e.g. for collinear destination points) are detected after. Either way the
homography is the identity, ``ok`` is False, and no NaN or inf reaches any gradient. (Hence
not kornia's ``find_homography_dlt``, which marks degenerate systems with NaN rather than a flag
and a finite fallback, and has no gap-guarded backward.) Applying homographies: xspec.geometry.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_SQRT2 = math.sqrt(2.0)
_DIST_EPS = 1e-12  # px^2 under the square roots of point distances: finite gradients at 0


def inlier_score(err: Tensor, a: float = 50.0, b: float = 5.0) -> Tensor:
    """Soft inlier score s_I = 1 / (1 + exp(b (err / a - 1))).

    Args:
        err: (*) reprojection errors in pixels (>= 0).
        a: outlier threshold in pixels, where s_I = 1/2.
        b: sharpness of the decline.

    Returns:
        (*) in (0, 1): about 1 - exp(-b) at 0 error, 1/2 at ``a``, towards 0 beyond.
    """
    return torch.sigmoid(-b * (err / a - 1.0))


class _SmallestEigenvector(torch.autograd.Function):
    """Unit eigenvector of the smallest eigenvalue of symmetric (B, n, n) matrices -> (B, n).

    Backward: dv0 = sum_{i>0} v_i (v_i^T dM v0) / (l0 - l_i), with the gaps kept away from 0.
    """

    @staticmethod
    def forward(ctx, matrix: Tensor) -> Tensor:  # noqa: ANN001
        eigvals, eigvecs = torch.linalg.eigh(matrix)
        ctx.save_for_backward(eigvals, eigvecs)
        return eigvecs[..., 0]

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:  # noqa: ANN001
        eigvals, eigvecs = ctx.saved_tensors
        gaps = eigvals[..., :1] - eigvals[..., 1:]  # (B, n - 1), <= 0
        floor = 1e-12 * eigvals[..., -1:].abs().clamp_min(1.0)
        gaps = torch.minimum(gaps, -floor)
        others = eigvecs[..., 1:]  # (B, n, n - 1)
        coeff = (others.transpose(-1, -2) @ grad[..., None])[..., 0] / gaps
        u = (others @ coeff[..., None])[..., 0]  # (B, n)
        outer = u[..., :, None] * eigvecs[..., None, :, 0]
        return 0.5 * (outer + outer.transpose(-1, -2))


def _hartley(points: Tensor, weights: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Weighted Hartley normalisation.

    Args:
        points: (B, N, 2).
        weights: (B, N) summing to 1 (or all 0).

    Returns:
        (B, N, 2) points centred on the weighted centroid and scaled to a weighted mean distance
        of sqrt(2); (B, 2) the centroid; (B,) the weighted mean distance (the inverse scale
        times sqrt(2)).
    """
    centre = (weights[..., None] * points).sum(dim=1)
    centred = points - centre[:, None]
    dist = (centred.square().sum(dim=-1) + _DIST_EPS).sqrt()
    mean_dist = (weights * dist).sum(dim=1).clamp_min(1e-12)
    return centred * (_SQRT2 / mean_dist)[:, None, None], centre, mean_dist


def _design_matrix(src: Tensor, dst: Tensor) -> Tensor:
    """DLT rows of x' ~ H x: (B, N, 2), (B, N, 2) -> (B, 2N, 9), two rows per correspondence."""
    x, y = src.unbind(-1)
    u, v = dst.unbind(-1)
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    row1 = torch.stack([zero, zero, zero, -x, -y, -one, v * x, v * y, v], dim=-1)
    row2 = torch.stack([x, y, one, zero, zero, zero, -u * x, -u * y, -u], dim=-1)
    return torch.stack([row1, row2], dim=2).flatten(1, 2)


def _identity_system(batch: int, like: Tensor) -> Tensor:
    """(B, 9, 9) normal matrix with null vector vec(I) / sqrt(3) and all other eigenvalues 1."""
    h = torch.eye(3, dtype=like.dtype, device=like.device).flatten() / math.sqrt(3.0)
    system = torch.eye(9, dtype=like.dtype, device=like.device) - h[:, None] * h[None, :]
    return system.expand(batch, 9, 9)


def weighted_dlt(
    src: Tensor,
    dst: Tensor,
    weights: Tensor,
    rank_tol: float = 1e-6,
    min_weight: float = 1e-8,
    min_points: float = 4.0,
    det_tol: float = 1e-6,
) -> tuple[Tensor, Tensor]:
    """Homography from weighted correspondences by the Hartley-normalised DLT.

    Minimises sum_n w_n ||A_n h||^2 over unit h in the normalised frames, where A_n are the two
    DLT rows of correspondence n. Each point set is normalised with the weights (weighted
    centroid, weighted mean distance sqrt(2)). Only relative weights matter.

    Args:
        src: (B, N, 2) source points.
        dst: (B, N, 2) destination points.
        weights: (B, N) non-negative weights.
        rank_tol: a system is degenerate when its second-smallest eigenvalue is below
            ``rank_tol`` times its largest (normalised coordinates).
        min_weight: a system is degenerate when its total weight is below this.
        min_points: a system is degenerate when the effective number of correspondences,
            (sum w)^2 / sum w^2, is below this.
        det_tol: the solution is degenerate when the determinant of the unit-norm homography
            of the normalised frames is below this in magnitude (about 0.1 to 0.19 for a
            well-conditioned one; 0 for collinear destination points).

    Returns:
        (B, 3, 3) homographies src -> dst with H[2, 2] = 1 (identity where not ok), in the dtype
        of ``src``; (B,) bool ``ok``. Values and gradients are finite for every input with finite
        entries, degenerate or not.
    """
    if src.shape != dst.shape or src.ndim != 3 or src.shape[-1] != 2:
        raise ValueError(
            f"weighted_dlt: src and dst must be (B, N, 2), got {src.shape}, {dst.shape}"
        )
    if weights.shape != src.shape[:2]:
        raise ValueError(
            f"weighted_dlt: weights must be {tuple(src.shape[:2])}, got {weights.shape}"
        )
    out_dtype = src.dtype
    src, dst, weights = src.double(), dst.double(), weights.double().clamp_min(0.0)
    batch = src.shape[0]

    total = weights.sum(dim=1)
    w = weights / total.clamp_min(1e-300)[:, None]
    src_n, src_c, src_d = _hartley(src, w)
    dst_n, dst_c, dst_d = _hartley(dst, w)
    design = _design_matrix(src_n, dst_n)  # (B, 2N, 9)
    normal = (design * w.repeat_interleave(2, dim=1)[..., None]).transpose(-1, -2) @ design

    with torch.no_grad():
        eigvals = torch.linalg.eigvalsh(torch.nan_to_num(normal))
        n_eff = total.square() / weights.square().sum(dim=1).clamp_min(1e-300)
        ok = (
            normal.isfinite().flatten(1).all(dim=1)
            & (total > min_weight)
            & (n_eff > min_points - 1e-6)
            & (eigvals[:, 1] > rank_tol * eigvals[:, -1].clamp_min(1e-300))
        )
    system = torch.where(ok[:, None, None], normal, _identity_system(batch, normal))
    h_norm = _SmallestEigenvector.apply(system).reshape(batch, 3, 3)

    zero, one = torch.zeros_like(total), torch.ones_like(total)
    s_src = _SQRT2 / src_d
    t_src = torch.stack(
        [
            torch.stack([s_src, zero, -s_src * src_c[:, 0]], -1),
            torch.stack([zero, s_src, -s_src * src_c[:, 1]], -1),
            torch.stack([zero, zero, one], -1),
        ],
        dim=1,
    )
    s_dst = dst_d / _SQRT2
    t_dst_inv = torch.stack(
        [
            torch.stack([s_dst, zero, dst_c[:, 0]], -1),
            torch.stack([zero, s_dst, dst_c[:, 1]], -1),
            torch.stack([zero, zero, one], -1),
        ],
        dim=1,
    )
    homography = t_dst_inv @ h_norm @ t_src
    h22 = homography[:, 2, 2]
    with torch.no_grad():
        ok = ok & (torch.linalg.det(h_norm).abs() > det_tol)
        ok = ok & (h22.abs() > 1e-10 * homography.flatten(1).norm(dim=1))
    homography = homography / torch.where(ok, h22, one)[:, None, None]
    eye = torch.eye(3, dtype=homography.dtype, device=homography.device).expand_as(homography)
    homography = torch.where(ok[:, None, None], homography, eye)
    return homography.to(out_dtype), ok
