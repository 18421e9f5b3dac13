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

from xspec.geometry import transform_points
from xspec.registration.estimate import weighted_dlt

SAMPLE_SIZE = 4
FIRST_BATCH = 128  # hypotheses in the first batch (a batch costs little more than its overhead)
PREVIEW_SIZE = 128  # matches every hypothesis is first scored on, when there are many more
PREVIEW_KEEP = 8  # hypotheses of a batch then scored on all matches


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
    """``num`` minimal samples of 4 distinct indices, drawn in proportion to ``sample_weights``
    (N,) (at least 4 positive): (num, 4) int64.

    Each sample is 4 draws with replacement, by inverting the weights' cumulative sum (cheap: 4
    uniforms per sample); samples with a repeated index are drawn again. A set of 4 distinct
    matches is therefore drawn with probability proportional to the product of their weights
    (for uniform weights: uniformly, as in plain RANSAC). This is close to, but not the same as,
    4 sequential draws without replacement (``torch.multinomial``), which the few samples still
    repeating after 8 redraws (possible only when the weight sits on very few matches) use.
    """
    return _MinimalSampler(sample_weights, generator)(num)


class _MinimalSampler:
    """:func:`sample_minimal_sets` with the cumulative sum computed once for many batches."""

    def __init__(self, sample_weights: Tensor, generator: torch.Generator | None) -> None:
        self.probs = sample_weights.double()
        self.cdf = self.probs.cumsum(0)
        # guards u * total rounding up to the total
        self.last = int(torch.nonzero(self.probs > 0)[-1])
        self.generator = generator

    def _draw(self, k: int) -> Tensor:
        u = torch.rand(
            k, SAMPLE_SIZE, dtype=torch.float64, device=self.cdf.device, generator=self.generator
        )
        return torch.searchsorted(self.cdf, u.mul_(self.cdf[-1]), right=True).clamp_max_(self.last)

    def __call__(self, num: int) -> Tensor:
        idx = self._draw(num)
        for _ in range(8):
            repeats = _has_repeats(idx)
            if not bool(repeats.any()):
                return idx
            idx[repeats] = self._draw(int(repeats.sum()))
        repeats = _has_repeats(idx)
        if bool(repeats.any()):
            rows = self.probs.expand(int(repeats.sum()), -1)
            idx[repeats] = torch.multinomial(
                rows, SAMPLE_SIZE, replacement=False, generator=self.generator
            )
        return idx


def _has_repeats(idx: Tensor) -> Tensor:
    """(K, 4) indices -> (K,) bool, a row holds an index twice."""
    ordered = idx.sort(dim=1).values
    return (ordered[:, 1:] == ordered[:, :-1]).any(dim=1)


def minimal_homographies(src: Tensor, dst: Tensor) -> tuple[Tensor, Tensor]:
    """Homographies through 4 point correspondences each, by one 8 x 8 solve (H[2, 2] = 1).

    Cheaper than the general weighted DLT for RANSAC hypotheses. Solved in float64 in
    coordinates centred on and scaled by each sample's own spread, so pixel magnitudes do not
    hurt the conditioning.

    Args:
        src, dst: (K, 4, 2).
    Returns:
        (K, 3, 3) in the input dtype (identity where not ok) and (K,) bool ok: False for
        samples with 3 collinear points on either side, or a singular or non-finite solve.
    """
    s, d = src.double(), dst.double()
    ts, ss = _centre_scale(s)
    td, sd = _centre_scale(d)
    ns, nd = (s - ts) * ss, (d - td) * sd
    x, y = ns[..., 0], ns[..., 1]
    u, v = nd[..., 0], nd[..., 1]
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    rows_u = torch.stack([x, y, one, zero, zero, zero, -u * x, -u * y], -1)
    rows_v = torch.stack([zero, zero, zero, x, y, one, -v * x, -v * y], -1)
    a = torch.cat([rows_u, rows_v], dim=1)  # (K, 8, 8)
    b = torch.cat([u, v], dim=1)
    h, info = torch.linalg.solve_ex(a, b)
    hn = torch.cat([h, torch.ones_like(h[:, :1])], dim=1).reshape(-1, 3, 3)
    # Undo the normalisation, H = T_d^-1 Hn T_s, with T(p) = (p - c) s written out:
    # right factor scales the first two columns and shifts the third, left factor the rows.
    cs, cd = ts[:, 0], td[:, 0]  # (K, 2)
    a, bd = ss[:, 0], sd[:, 0]  # (K, 1)
    m = torch.cat(
        [hn[:, :, :2] * a[:, None], hn[:, :, 2:] - a[:, None] * (hn[:, :, :2] @ cs[..., None])], 2
    )
    hom = torch.cat([m[:, :2] / bd[:, None] + cd[..., None] * m[:, 2:], m[:, 2:]], 1)
    hom = hom / hom[:, 2:, 2:]
    ok = (info == 0) & hom.flatten(1).isfinite().all(dim=1)
    ok &= ~_collinear_triplets(torch.cat([s, d])).reshape(2, -1).any(dim=0)
    eye = torch.eye(3, dtype=hom.dtype, device=hom.device)
    hom = torch.where(ok[:, None, None], hom, eye)
    return hom.to(src.dtype), ok


def _centre_scale(points: Tensor) -> tuple[Tensor, Tensor]:
    """(K, 4, 2) -> centroid (K, 1, 2) and scale (K, 1, 1) giving a mean distance of sqrt 2."""
    centre = points.mean(dim=1, keepdim=True)
    spread = (points - centre).norm(dim=-1).mean(dim=1, keepdim=True)[..., None]
    return centre, 1.4142135623730951 / spread.clamp_min(1e-12)


_TRIPLETS = ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))


def _collinear_triplets(points: Tensor, tol: float = 1e-9) -> Tensor:
    """(K, 4, 2) -> (K,) bool: some 3 of the 4 points are (nearly) collinear."""
    centred = points - points.mean(dim=1, keepdim=True)
    scale = centred.square().sum(dim=(1, 2)).clamp_min(1e-30)
    tri = centred[:, _TRIPLETS]  # (K, 4, 3, 2)
    e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    cross = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]  # (K, 4)
    return (cross.abs() <= tol * scale[:, None]).any(dim=1)


def reprojection_errors(homographies: Tensor, src: Tensor, dst: Tensor) -> Tensor:
    """Forward transfer error of every match under every hypothesis.

    Args:
        homographies: (K, 3, 3).
        src, dst: (N, 2).

    Returns:
        (K, N) ||H_k src_n - dst_n|| in pixels (inf for points mapped to infinity).
    """
    return squared_errors(homographies, src, dst).sqrt_()


def squared_errors(homographies: Tensor, src: Tensor, dst: Tensor) -> Tensor:
    """(K, 3, 3), (N, 2), (N, 2) -> (K, N) squared transfer errors (inf where undefined):
    the points shared by all hypotheses (one product), exact division, then in-place passes."""
    mapped = transform_points(homographies.to(src.dtype), src, eps=0.0)  # (K, N, 2)
    diff = mapped.sub_(dst).square_()
    return diff[..., 0].add_(diff[..., 1]).nan_to_num_(nan=torch.inf)


def _score(
    hyps: Tensor,
    ok: Tensor,
    src: Tensor,
    dst: Tensor,
    threshold_sq: float,
    preview: Tensor | None,
) -> tuple[int, int, Tensor]:
    """Best hypothesis of a batch: (inlier count, index, (N,) inliers).

    With a ``preview`` subset of match indices, every hypothesis is first scored on those
    matches only, and the full set decides among the best ``PREVIEW_KEEP`` of them.
    """
    candidates = torch.nonzero(ok)[:, 0]
    if preview is not None and len(candidates) > PREVIEW_KEEP:
        sub = squared_errors(hyps[candidates], src[preview], dst[preview]) < threshold_sq
        keep = sub.sum(dim=1).topk(PREVIEW_KEEP).indices
        candidates = candidates[keep]
    if len(candidates) == 0:
        return 0, 0, torch.zeros(src.shape[0], dtype=torch.bool, device=src.device)
    inliers = squared_errors(hyps[candidates], src, dst) < threshold_sq
    count, j = (int(v) for v in inliers.sum(dim=1).max(dim=0))
    return count, int(candidates[j]), inliers[j]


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

    Each hypothesis is 4 distinct matches drawn without replacement in proportion to
    ``sample_weights`` (:func:`sample_minimal_sets`) and solved exactly
    (:func:`minimal_homographies`); the best hypothesis has the most matches with reprojection
    error below ``threshold_px``. With more than ``4 * PREVIEW_SIZE`` matches, each batch's
    hypotheses are first scored on a fixed random subset of ``PREVIEW_SIZE`` matches and only the
    best ``PREVIEW_KEEP`` of them on all (a preemptive test in the spirit of Nister's preemptive
    RANSAC; it can pass over a hypothesis that a full count would have kept, never changes what
    the stopping rule measures). Hypotheses come in batches that start at ``FIRST_BATCH`` and
    double up to ``batch_hypotheses``, so an easy pair stops after the first batch. With
    ``refine`` the best is re-estimated by the (unweighted) DLT on its inliers, and the
    refit is kept if it has at least as many inliers.

    Args:
        src: (N, 2) source points.
        dst: (N, 2) matched destination points.
        sample_weights: (N,) non-negative sampling weights (e.g. s_K s_K s_M).
        threshold_px: inlier threshold on the reprojection error, in pixels.
        confidence: probability of drawing at least one all-inlier sample (adaptive stopping).
        max_iters: most hypotheses drawn.
        generator: random source of the samples (on the device of ``sample_weights``).
        batch_hypotheses: most hypotheses solved at once.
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
    sampler = _MinimalSampler(probs, generator)

    best_count, best_h, best_inliers = 0, eye, failure.inliers
    threshold_sq = float(threshold_px) ** 2
    preview = None
    if n > 4 * PREVIEW_SIZE:
        preview = torch.randperm(n, generator=generator, device=device)[:PREVIEW_SIZE]
    needed, drawn, batch = float(max_iters), 0, min(FIRST_BATCH, batch_hypotheses)
    while drawn < min(needed, max_iters):
        k = int(min(batch, max_iters - drawn, math.ceil(needed) - drawn))
        batch = min(2 * batch, batch_hypotheses)
        idx = sampler(k)
        hyps, ok = minimal_homographies(src[idx], dst[idx])
        count, j, inliers = _score(hyps, ok, src, dst, threshold_sq, preview)
        drawn += k
        if count > best_count:
            best_count, best_h, best_inliers = count, hyps[j], inliers
            ratio = float(probs[inliers].sum() / total)
            needed = min(ransac_iterations(ratio, confidence), float(max_iters))

    if best_count < SAMPLE_SIZE:
        return failure._replace(iterations=drawn)
    if refine:
        refit, ok = weighted_dlt(src[None], dst[None], best_inliers[None].to(src.dtype))
        if bool(ok):
            inliers = squared_errors(refit, src, dst)[0] < threshold_sq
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
