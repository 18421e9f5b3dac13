"""Losses of pretraining (MultiPoint) and fine-tuning (task-oriented), as the paper states them.

Shapes: B batch, Hc x Wc cells of 8x8 pixels, D descriptor channels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from xspec.geometry import (
    apply_homography,
    from_homogeneous,
    normalize_homography,
    normalize_points,
    normalized_corners,
    safe_inverse,
    transform_points,
)
from xspec.model.network import CELL, DUSTBIN, cell_centers


def keypoint_class_weights(keypoint: float = 64 / 65, dustbin: float = 1 / 65) -> Tensor:
    """The paper's detector class weights rho: (65,), ``keypoint`` for the 64 positions."""
    weights = torch.full((65,), keypoint)
    weights[DUSTBIN] = dustbin
    return weights


def valid_cells(valid: Tensor, cell: int = 8) -> Tensor:
    """A cell counts only if all its pixels are valid: (B, H, W) bool -> (B, H/8, W/8) bool."""
    return -F.max_pool2d(-valid.float()[:, None], cell)[:, 0] > 0.5


def detector_loss(
    logits: Tensor, labels: Tensor, valid: Tensor, class_weights: Tensor | None = None
) -> Tensor:
    """Cross-entropy per cell over 65 classes, optionally weighted by the label's class.

    L_i = -rho[y_i] log softmax(k_i)[y_i], averaged over the valid cells (the paper's formula: a
    plain mean of the weighted cell losses, not torch's mean normalised by the summed weights).

    Args:
        logits: (B, 65, Hc, Wc) detector logits.
        labels: (B, Hc, Wc) int64 in [0, 64]; 64 is the dustbin (no keypoint).
        valid: (B, Hc, Wc) bool, the cells that count.
        class_weights: (65,) rho, or None for MultiPoint's unweighted loss.
    Returns:
        () the mean loss; 0 if no cell is valid.
    """
    ce = F.cross_entropy(logits.float(), labels, reduction="none")
    if class_weights is not None:
        ce = ce * class_weights.to(ce)[labels]
    mask = valid.to(ce.dtype)
    return (ce * mask).sum() / mask.sum().clamp(min=1.0)


def descriptor_correspondence(
    homography: Tensor, shape: tuple[int, int], threshold: float = 4.0
) -> Tensor:
    """Which source and target cells see the same place, as a dense mask.

    Source cell centres are warped by H (source -> target pixels) and compared with the target
    cell centres (pixel-centre convention, see ``xspec.model.network``).

    Args:
        homography: (B, 3, 3) source -> target pixels.
        shape: (Hc, Wc) cells.
    Returns:
        (B, Hc*Wc, Hc*Wc) bool, s_ij = ||H p_i - p_j|| <= threshold (row-major cells): the
        pairs of :func:`descriptor_positives`.
    """
    b, i, j = descriptor_positives(homography, shape, threshold)
    n = shape[0] * shape[1]
    mask = torch.zeros(len(homography), n, n, dtype=torch.bool, device=homography.device)
    mask[b, i, j] = True
    return mask


def descriptor_positives(
    homography: Tensor, shape: tuple[int, int], threshold: float = 4.0
) -> tuple[Tensor, Tensor, Tensor]:
    """The corresponding cells (s_ij of :func:`descriptor_correspondence`) as index triplets.

    The target cells are a regular grid, so only the k x k cells around each warped source
    centre (k = 1 + floor(2 threshold / 8); 2 x 2 at 4 px) can lie within ``threshold``: O(N k^2)
    candidates instead of all N^2 pairs, and each one's distance computed directly (a dense
    ``torch.cdist`` rounds |a|^2 + |b|^2 - 2 a.b, about 1e-3 px at 4 px).

    Args:
        homography: (B, 3, 3) source -> target pixels.
        shape: (Hc, Wc) cells.
    Returns:
        (b, i, j): (P,) int64 each, batch, source cell and target cell (row-major) of every
        pair within ``threshold``, in lexicographic order (that of ``mask.nonzero()``).
    """
    hc, wc = shape
    centres = cell_centers(hc, wc).to(homography)  # (N, 2)
    mapped = apply_homography(homography, centres.expand(len(homography), -1, -1))  # (B, N, 3)
    # Points behind the camera (w <= 0) correspond to nothing, wherever the division puts them.
    in_front = mapped[..., 2] > 1e-8
    bound = 8.0 * (max(hc, wc) + 2) + threshold  # beyond it no cell is in reach; keeps ints small
    warped = from_homogeneous(mapped, 1e-8).nan_to_num(bound, bound, -bound).clamp(-bound, bound)
    k = 1 + int(2 * threshold // CELL)
    offsets = torch.arange(k, device=homography.device)
    # The first cell whose centre (8 c + 3.5) can be within reach, then k along each axis.
    first = torch.ceil((warped - (CELL - 1) / 2 - threshold) / CELL).long()  # (B, N, 2)
    cols = first[..., 0, None, None] + offsets[None, :]  # (B, N, 1, k)
    rows = first[..., 1, None, None] + offsets[:, None]  # (B, N, k, 1)
    dx = warped[..., 0, None, None] - (cols * CELL + (CELL - 1) / 2).to(warped)
    dy = warped[..., 1, None, None] - (rows * CELL + (CELL - 1) / 2).to(warped)
    near = (dx.square() + dy.square()).sqrt() <= threshold  # (B, N, k, k)
    inside = (cols >= 0) & (cols < wc) & (rows >= 0) & (rows < hc)
    b, i, r, c = torch.nonzero(near & inside & in_front[..., None, None], as_tuple=True)
    j = rows[b, i, r, 0] * wc + cols[b, i, 0, c]
    return b, i, j


def descriptor_loss(
    source: Tensor,
    target: Tensor,
    homography: Tensor,
    source_valid: Tensor,
    target_valid: Tensor,
    lambda_p: float = 250.0,
    margin_p: float = 1.0,
    margin_n: float = 0.2,
    threshold: float = 4.0,
) -> Tensor:
    """MultiPoint's contrastive hinge loss over all source-target cell pairs.

    L_ij = lambda_p s_ij max(0, m_p - d_i.d_j) + (1 - s_ij) max(0, d_i.d_j - m_n), averaged over
    the pairs whose two cells are both valid.

    Args:
        source, target: (B, D, Hc, Wc) unit descriptors.
        homography: (B, 3, 3) source -> target pixels.
        source_valid, target_valid: (B, Hc, Wc) bool.
    Returns:
        () the mean loss; 0 if no pair is valid.
    """
    hc, wc = source.shape[-2:]
    vs, vt = source_valid.flatten(1), target_valid.flatten(1)  # (B, N)
    dtype = torch.promote_types(source.dtype, torch.float32)
    ds = source.to(dtype).flatten(2).transpose(1, 2) * vs[..., None]  # (B, N, D), 0 if invalid
    dt = target.to(dtype).flatten(2) * vt[:, None, :]  # (B, D, N)
    # Every valid pair as a negative, densely; the positives (at most two per cell at 4 px)
    # swap their negative term for the positive one, sparsely. An invalid cell's descriptor is
    # 0 here: its pairs cost max(0, -m_n) each, taken off again, and pass no gradient.
    negatives = (ds @ dt - margin_n).clamp_min_(0.0).sum()
    pairs = (vs.sum(dim=1) * vt.sum(dim=1)).sum()
    invalid_pairs = vs.shape[0] * vs.shape[1] * vt.shape[1] - pairs
    negatives = negatives - invalid_pairs * max(0.0, -margin_n)
    b, i, j = descriptor_positives(homography, (hc, wc), threshold)
    keep = vs[b, i] & vt[b, j]
    b, i, j = b[keep], i[keep], j[keep]
    dot = (ds[b, i] * dt[b, :, j]).sum(dim=-1)
    swap = lambda_p * F.relu(margin_p - dot) - F.relu(dot - margin_n)
    return (negatives + swap.sum()) / pairs.clamp(min=1)


def dual_softmax_loss(
    source: Tensor,
    target: Tensor,
    homography: Tensor,
    source_valid: Tensor,
    target_valid: Tensor,
    temperature: float = 0.1,
    threshold: float = 4.0,
) -> Tensor:
    """Matching cross-entropy in both directions (XFeat's and LoFTR's dual-softmax objective).

    With S_ij = d_i.d_j / temperature over the valid cells, each source cell with a
    correspondence (s_ij of :func:`descriptor_correspondence`) scores -log sum_{j: s_ij}
    softmax_j(S_i.)_j, each such target cell the same over the sources; the two means are
    added. Unlike the hinge loss, every other cell of the image is a competitor.

    Args:
        source, target: (B, D, Hc, Wc) unit descriptors.
        homography: (B, 3, 3) source -> target pixels.
        source_valid, target_valid: (B, Hc, Wc) bool.
    Returns:
        () the loss; 0 if no cell has a correspondence.
    """
    hc, wc = source.shape[-2:]
    vs, vt = source_valid.flatten(1), target_valid.flatten(1)  # (B, N)
    dtype = torch.promote_types(source.dtype, torch.float32)
    scaled = source.to(dtype).flatten(2).transpose(1, 2) / temperature  # (B, N, D)
    sim = scaled @ target.to(dtype).flatten(2)  # (B, N, N)
    # log sum_{j: s_ij} softmax_j(S_i.)_j = LSE_{j: s_ij} S_ij - LSE_{valid j} S_ij: the dense
    # (B, N, N) passes are the two normalisers alone (:class:`_ValidLogSumExp`); the positives
    # (a cell has at most two within 4 px) are summed sparsely (benchmarks/speed.py, section 7).
    b, i, j = descriptor_positives(homography, (hc, wc), threshold)
    keep = vs[b, i] & vt[b, j]
    b, i, j = b[keep], i[keep], j[keep]
    picked = sim[b, i, j]
    norms = _ValidLogSumExp.apply(sim, vs, vt)
    losses = []
    for norm, rows in zip(norms, (i, j), strict=True):
        key = b * norm.shape[1] + rows
        matched, has = _sparse_logsumexp(picked, key, norm.numel())
        matched = matched.view_as(norm) - norm
        losses.append(-torch.where(has.view_as(norm), matched, 0.0).sum() / has.sum().clamp(min=1))
    return losses[0] + losses[1]


class _ValidLogSumExp(torch.autograd.Function):
    """Both log-sum-exps of (B, N, M) ``sim`` over its valid entries: each row's over the valid
    columns, each column's over the valid rows ((B, N) and (B, M)).

    Autograd's ``masked_fill(...).logsumexp(...)`` twice keeps two masked copies and two
    exponentials and in backward masks and exponentiates again; this keeps one copy masked
    both ways (a row's entries in invalid rows never meet its normaliser, and the other way) and
    forms the gradient, softmax_row g_row + softmax_col g_col, in one buffer. Rows or columns
    that are invalid get a normaliser too (of the floor value); their gradient must be 0.
    """

    @staticmethod
    def forward(ctx, sim: Tensor, row_valid: Tensor, col_valid: Tensor) -> tuple[Tensor, Tensor]:
        valid = row_valid[:, :, None] & col_valid[:, None, :]
        masked = sim.masked_fill(~valid, torch.finfo(sim.dtype).min)
        rows, cols = masked.logsumexp(dim=2), masked.logsumexp(dim=1)
        ctx.save_for_backward(masked, rows, cols)
        return rows, cols

    @staticmethod
    def backward(ctx, grad_rows: Tensor, grad_cols: Tensor) -> tuple[Tensor, None, None]:
        masked, rows, cols = ctx.saved_tensors
        grad = (masked - rows[:, :, None]).exp_().mul_(grad_rows[:, :, None])
        grad += (masked - cols[:, None, :]).exp_().mul_(grad_cols[:, None, :])
        return grad, None, None


def _sparse_logsumexp(values: Tensor, key: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """log sum exp of the ``values`` (K,) that share a ``key`` (K,) in [0, size): (size,) each,
    and whether any value has that key ((size,) bool; 0 where none)."""
    has = torch.zeros(size, dtype=torch.bool, device=values.device).index_fill_(0, key, True)
    shift = torch.full((size,), float("-inf"), dtype=values.dtype, device=values.device)
    # The per-key maximum keeps exp in range; any constant shift gives the same gradient.
    shift = shift.scatter_reduce(0, key, values.detach(), "amax").where(has, 0.0)
    total = torch.zeros(size, dtype=values.dtype, device=values.device)
    total = total.index_add(0, key, (values - shift[key]).exp())
    return torch.where(has, total.clamp(min=torch.finfo(values.dtype).tiny).log() + shift, 0.0), has


# Task-based losses (fine-tuning). Homographies map source to target pixels; they are compared
# in coordinates normalised to [-1, 1] (xspec.geometry: x_n = (2x + 1) / W - 1, the image's outer
# corners at (+-1, +-1)), scaled so that H_n[2, 2] = 1, so the losses do not depend on the scale
# of their inputs. Points are warped with eps = 1e-8 in the rounding order of ``split=True``.


def welsch(x: Tensor, c: float = 0.1) -> Tensor:
    """Welsch robust loss 1 - exp(-(x / c)^2 / 2), element-wise: (*) -> (*) in [0, 1)."""
    return 1.0 - torch.exp(-0.5 * (x / c).square())


def _warp(homography: Tensor, points: Tensor) -> Tensor:
    """(B, 3, 3), (B, N, 2) -> (B, N, 2) normalised points, homogeneous w kept at least 1e-8."""
    return transform_points(homography, points, 1e-8, split=True)


def _batch_mean(per_pair: Tensor, mask: Tensor | None) -> Tensor:
    """(B,) -> () mean over the pairs where ``mask`` (B,) bool is True; 0 if there are none."""
    if mask is None:
        return per_pair.mean()
    kept = torch.where(mask, per_pair, torch.zeros_like(per_pair))
    return kept.sum() / mask.sum().clamp(min=1).to(per_pair.dtype)


def _residual_homographies(
    h_est: Tensor, h_gt: Tensor, image_size: tuple[int, int]
) -> tuple[Tensor, Tensor]:
    """H_gt_n^-1 H_est_n and H_est_n^-1 H_gt_n, both (B, 3, 3), normalised coordinates."""
    est = normalize_homography(h_est, image_size)
    gt = normalize_homography(h_gt.to(h_est), image_size)
    return safe_inverse(gt) @ est, safe_inverse(est) @ gt


def corner_loss(
    h_est: Tensor,
    h_gt: Tensor,
    image_size: tuple[int, int],
    c: float = 0.1,
    mask: Tensor | None = None,
) -> Tensor:
    """Corner loss: Welsch of C - H_gt^-1 H_est C and C - H_est^-1 H_gt C, C the normalised
    image corners (+-1, +-1), averaged over the 2 x 2 x 4 elements and the pairs.

    Args:
        h_est, h_gt: (B, 3, 3) source -> target pixels.
        image_size: (H, W).
        c: Welsch scale.
        mask: (B,) bool, the pairs that count (e.g. ``Estimate.ok``); None for all.

    Returns:
        () the mean loss; 0 if no pair counts.
    """
    forward, inverse = _residual_homographies(h_est, h_gt, image_size)
    corners = normalized_corners(h_est.dtype, h_est.device).expand(h_est.shape[0], 4, 2)
    errors = torch.stack([corners - _warp(forward, corners), corners - _warp(inverse, corners)], 1)
    return _batch_mean(welsch(errors, c).flatten(1).mean(dim=1), mask)


def frobenius_loss(
    h_est: Tensor,
    h_gt: Tensor,
    image_size: tuple[int, int],
    c: float = 0.1,
    mask: Tensor | None = None,
) -> Tensor:
    """Frobenius loss: Welsch of H_gt^-1 H_est - I and H_est^-1 H_gt - I (normalised
    coordinates), averaged over the 2 x 9 elements and the pairs.

    Args:
        h_est, h_gt: (B, 3, 3) source -> target pixels.
        image_size: (H, W).
        c: Welsch scale.
        mask: (B,) bool, the pairs that count; None for all.

    Returns:
        () the mean loss; 0 if no pair counts.
    """
    forward, inverse = _residual_homographies(h_est, h_gt, image_size)
    eye = torch.eye(3, dtype=forward.dtype, device=forward.device)
    errors = torch.stack([forward - eye, inverse - eye], dim=1)
    return _batch_mean(welsch(errors, c).flatten(1).mean(dim=1), mask)


def transfer_loss(
    h_gt: Tensor,
    src_points: Tensor,
    dst_points: Tensor,
    image_size: tuple[int, int],
    c: float = 0.1,
    mask: Tensor | None = None,
) -> Tensor:
    """Transfer loss: Welsch of H_gt Q_s - Q_t and H_gt^-1 Q_t - Q_s over all matches
    (normalised coordinates), averaged over the 2 x 2 x N elements and the pairs.

    Args:
        h_gt: (B, 3, 3) source -> target pixels.
        src_points: (B, N, 2) source keypoints, pixels.
        dst_points: (B, N, 2) their (pseudo-)targets, pixels.
        image_size: (H, W).
        c: Welsch scale.
        mask: (B,) bool, the pairs that count; None for all (the loss does not depend on the
            estimated homography, so failed estimates may count).

    Returns:
        () the mean loss; 0 if no pair counts.
    """
    gt = normalize_homography(h_gt.to(src_points), image_size)
    src, dst = normalize_points(src_points, image_size), normalize_points(dst_points, image_size)
    errors = torch.stack([_warp(gt, src) - dst, _warp(safe_inverse(gt), dst) - src], dim=1)
    return _batch_mean(welsch(errors, c).flatten(1).mean(dim=1), mask)
