"""RANSAC for homographies whose minimal samples are drawn in proportion to match weights.

Shapes: N correspondences of one image pair, K hypotheses per batch; points are (x, y) pixels.
Hypotheses are solved and scored in batches of K (batched 4-point DLT, all reprojection errors at
once); the loop only runs over batches, and stops adaptively once enough samples were drawn for
the requested confidence under the best inlier ratio so far.

The inlier ratio of the stopping rule is the sampling-weighted one, sum_inliers p / sum p, the
chance that one weighted draw is an inlier; with uniform weights it is the usual count ratio.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from xspec.registration.estimate import transform_points, weighted_dlt

SAMPLE_SIZE = 4


class RansacResult(NamedTuple):
    """Outcome of :func:`weighted_ransac` (a tuple: ``H, inliers, ok, iterations = result``).

    Attributes:
        homography: (3, 3) src -> dst, H[2, 2] = 1; identity if not ok.
        inliers: (N,) bool, reprojection error of the returned homography below the threshold.
        ok: whether a non-degenerate hypothesis with at least 4 inliers was found.
        iterations: number of hypotheses drawn.
    """

    homography: Tensor
    inliers: Tensor
    ok: bool
    iterations: int


def ransac_iterations(
    inlier_ratio: float, confidence: float, sample_size: int = SAMPLE_SIZE
) -> float:
    """Samples needed to draw one all-inlier sample with probability ``confidence``:
    log(1 - confidence) / log(1 - inlier_ratio ** sample_size); inf for a zero inlier ratio."""
    p_good = inlier_ratio**sample_size
    if p_good <= 0.0:
        return math.inf
    if p_good >= 1.0:
        return 1.0
    return math.log(1.0 - confidence) / math.log1p(-p_good)


def sample_minimal_sets(
    sample_weights: Tensor, num: int, generator: torch.Generator | None = None
) -> Tensor:
    """``num`` minimal samples of 4 distinct indices, drawn with probability proportional to
    ``sample_weights`` (N,) (at least 4 positive): (num, 4) int64."""
    probs = sample_weights.double().expand(num, -1)
    return torch.multinomial(probs, SAMPLE_SIZE, replacement=False, generator=generator)


def reprojection_errors(homographies: Tensor, src: Tensor, dst: Tensor) -> Tensor:
    """Forward transfer error of every match under every hypothesis.

    Args:
        homographies: (K, 3, 3).
        src, dst: (N, 2).

    Returns:
        (K, N) ||H_k src_n - dst_n|| in pixels.
    """
    k = homographies.shape[0]
    mapped = transform_points(homographies, src.expand(k, -1, -1))
    return (mapped - dst).norm(dim=-1)


def weighted_ransac(
    src: Tensor,
    dst: Tensor,
    sample_weights: Tensor,
    threshold_px: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    generator: torch.Generator | None = None,
    batch_hypotheses: int = 256,
    refine: bool = True,
) -> RansacResult:
    """Homography by RANSAC with minimal samples drawn with probability proportional to weights.

    Each hypothesis is 4 distinct matches drawn by ``torch.multinomial`` without replacement from
    ``sample_weights``; the best hypothesis has the most matches with reprojection error below
    ``threshold_px``. With ``refine`` it is re-estimated by the (unweighted) DLT on its inliers,
    and the refit is kept if it has at least as many inliers.

    Args:
        src: (N, 2) source points.
        dst: (N, 2) matched destination points.
        sample_weights: (N,) non-negative sampling weights (e.g. s_K s_K s_M).
        threshold_px: inlier threshold on the reprojection error, in pixels.
        confidence: probability of drawing at least one all-inlier sample (adaptive stopping).
        max_iters: most hypotheses drawn.
        generator: random source of the samples (on the device of ``sample_weights``).
        batch_hypotheses: hypotheses solved at once.
        refine: refit the best hypothesis on its inliers.

    Returns:
        :class:`RansacResult`. Fewer than 4 matches with positive finite weight is a failure.
    """
    n = src.shape[0]
    device = src.device
    eye = torch.eye(3, dtype=src.dtype, device=device)
    failure = RansacResult(eye, torch.zeros(n, dtype=torch.bool, device=device), False, 0)
    valid = sample_weights.isfinite() & (sample_weights > 0)
    if n < SAMPLE_SIZE or int(valid.sum()) < SAMPLE_SIZE:
        return failure
    src, dst = src.detach(), dst.detach()
    probs = torch.where(valid, sample_weights.detach(), 0.0).double()
    total = probs.sum()

    best_count, best_h, best_inliers = 0, eye, failure.inliers
    needed, drawn = float(max_iters), 0
    while drawn < min(needed, max_iters):
        k = int(min(batch_hypotheses, max_iters - drawn, math.ceil(needed) - drawn))
        idx = sample_minimal_sets(probs, k, generator)
        hyps, ok = weighted_dlt(src[idx], dst[idx], torch.ones(k, SAMPLE_SIZE, device=device))
        inliers = (reprojection_errors(hyps, src, dst) < threshold_px) & ok[:, None]
        counts = inliers.sum(dim=1)
        count, j = (int(v) for v in counts.max(dim=0))
        drawn += k
        if count > best_count:
            best_count, best_h, best_inliers = count, hyps[j], inliers[j]
            ratio = float(probs[inliers[j]].sum() / total)
            needed = min(ransac_iterations(ratio, confidence), float(max_iters))

    if best_count < SAMPLE_SIZE:
        return failure._replace(iterations=drawn)
    if refine:
        refit, ok = weighted_dlt(src[None], dst[None], best_inliers[None].to(src.dtype))
        if bool(ok):
            inliers = reprojection_errors(refit, src, dst)[0] < threshold_px
            if int(inliers.sum()) >= best_count:
                best_h, best_inliers = refit[0], inliers
    return RansacResult(best_h, best_inliers, True, drawn)


def weighted_ransac_batch(
    src: Tensor,
    dst: Tensor,
    sample_weights: Tensor,
    threshold_px: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    seed: int = 0,
    batch_hypotheses: int = 256,
    refine: bool = True,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`weighted_ransac` for each pair of a batch, each with its own generator seeded by
    ``seed``, so a pair's result does not depend on its position in the batch.

    Args:
        src, dst: (B, N, 2).
        sample_weights: (B, N).

    Returns:
        (B, 3, 3) homographies, (B, N) bool inliers, (B,) bool ok, (B,) int64 iterations.
    """
    results = []
    for s, d, w in zip(src, dst, sample_weights, strict=True):
        generator = torch.Generator(device=src.device).manual_seed(seed)
        results.append(
            weighted_ransac(
                s, d, w, threshold_px, confidence, max_iters, generator, batch_hypotheses, refine
            )
        )
    device = src.device
    return (
        torch.stack([r.homography for r in results]),
        torch.stack([r.inliers for r in results]),
        torch.tensor([r.ok for r in results], dtype=torch.bool, device=device),
        torch.tensor([r.iterations for r in results], dtype=torch.int64, device=device),
    )
