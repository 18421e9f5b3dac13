"""RANSAC for homographies whose minimal samples are drawn in proportion to match weights, with
local optimisation (LO-RANSAC) and an iteration count that honours the confidence.

Shapes: N correspondences of one image pair, K hypotheses per batch; points are (x, y) pixels.

One call (:func:`weighted_ransac`):

1. The matches are put in a random order and each side is centred on its mean and scaled to a
   mean distance of sqrt 2; hypotheses are solved and scored in that frame (the threshold
   scaled with the destination side).
2. Minimal samples of 4 distinct matches are drawn with probability proportional to the product
   of their weights (:func:`sample_minimal_sets`), in rounds of ``FIRST_BATCH`` samples that
   double up to ``ROUND_MAX``.
3. A sample is a hypothesis only if it passes OpenCV's orientation check: no three of its points
   collinear, and each of its 4 point triplets keeps its orientation from source to destination,
   or each flips (a homography with all points on one side of its vanishing line does one or the
   other). Random outlier samples pass about 1 time in 5; an all-inlier sample passes whatever
   the weights. Only hypotheses count as iterations, as in ``cv2.findHomography``.
4. Hypotheses are solved in closed form (H = M_dst adj(M_src), M the map from the canonical
   projective basis to a sample, written with the sample's triplet determinants) and their
   inliers counted in parts that grow from ``FIRST_PART``, with a bail-out test once a best
   model is known (:class:`_Problem`).
5. Local optimisation (``refine``): whenever a part holds a hypothesis with more inliers than the
   best so far, it is refitted by the weighted DLT of its inliers (weights: ``fit_weights``,
   by default the sampling weights; in the frame of step 1, not normalised again on the
   inliers) and re-scored, again while the inlier set grows (at most ``LO_ITERS`` refits; a
   refit with fewer inliers is not taken); the result competes as the new best. The model
   returned is the weighted DLT of the best's consensus set (one more refit where the last one
   was fitted to another set), with the inliers of that model.
6. Adaptive count: after each new best the run stops once k hypotheses make
   1 - (1 - w^4)^k >= confidence, capped at ``max_iters``. With weighted sampling, w^4 is the
   probability that one weighted minimal sample is all inliers, e_4(p_I) / e_4(p) (e_4 the 4th
   elementary symmetric polynomial of the sampling weights of the inliers and of all matches,
   :func:`all_inlier_probability`), and w its fourth root: for uniform weights this is
   C(m, 4) / C(n, 4), about (m / n)^4. It is not the weighted share of inliers, sum_I p / sum p,
   whose 4th power overrates the samples when the weight sits on few matches (4 distinct ones
   are drawn). Not counting the samples the orientation check rejects only makes the bound
   cautious: those are almost never all inliers.

The per-hypothesis algebra is small, so it runs in numpy on the CPU with one OpenBLAS thread:
torch dispatch, and thread pools that wake for arrays of a few hundred numbers (on a busy
machine, milliseconds per operation), cost more than the arithmetic. Tensors come in and go out
on their device; the randomness comes from the torch generator (one 63-bit draw per call seeds
numpy's PCG64).

OpenCV's estimators (:func:`opencv_homography`, :func:`opencv_ransac_batch`) stand beside it as
options of both pipelines (``estimator`` in ``RansacParams``): ``opencv_ransac``
(``cv2.RANSAC`` with its Levenberg-Marquardt refinement, the classical pipeline's default),
``magsac`` (MAGSAC++, ``cv2.USAC_MAGSAC``'s settings) and ``prosac`` (PROSAC, ``cv2.USAC_PROSAC``'s
settings, the points sampled in descending order of a quality: descriptor similarity, or the
sampling weights). ``lo_ransac`` is :func:`weighted_ransac` (the weighted pipeline's default).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from typing import NamedTuple

import cv2
import numpy as np
import torch
from threadpoolctl import ThreadpoolController
from torch import Tensor

from xspec.geometry import transform_points

SAMPLE_SIZE = 4
FIRST_BATCH = 128  # minimal samples of the first round; rounds double up to ROUND_MAX
ROUND_MAX = 2048  # most minimal samples drawn in one round
FIRST_PART = 16  # hypotheses counted before the first local optimisation; parts then double
COUNT_BLOCK = 32768  # hypotheses x matches counted in one matrix product (cache-sized)
STAGES = (128, 512)  # matches counted before each bail-out test (when there are twice as many)
BAIL_OUT_Z = 3.1  # z of the bail-out bound: a hypothesis as good as the best is dropped < 1e-3
LO_ITERS = 10  # most refits of one local optimisation
MAX_DRAWS_PER_ITER = 20  # minimal samples drawn per allowed hypothesis, at most
COLLINEAR_TOL = 1e-10  # |triplet determinant| in a normalised frame at or below which: collinear
_SQRT2 = math.sqrt(2.0)

ESTIMATORS = ("opencv_ransac", "lo_ransac", "magsac", "prosac")  # ``RansacParams.estimator``
OPENCV_ESTIMATORS = ("opencv_ransac", "magsac", "prosac")
# cv2.USAC_MAGSAC's and cv2.USAC_PROSAC's settings (OpenCV's usac ``setParameters``; the same
# homographies and masks bit for bit as the flags at generator state 0, OpenCV 5.1, on 1000
# matches at 30/60/80 % outliers), as UsacParams so that the seed reaches the generator: the
# flags always start it at 0, and cv2.setRNGSeed does not reach USAC.
_USAC = {
    "magsac": {
        "sampler": cv2.SAMPLING_UNIFORM,
        "score": cv2.SCORE_METHOD_MAGSAC,
        "loMethod": cv2.LOCAL_OPTIM_SIGMA,
        "loSampleSize": 75,
        "loIterations": 15,
    },
    "prosac": {
        "sampler": cv2.SAMPLING_PROSAC,
        "score": cv2.SCORE_METHOD_MSAC,
        "loMethod": cv2.LOCAL_OPTIM_INNER_LO,
        "loSampleSize": 12,
        "loIterations": 15,
    },
}


class RansacResult(NamedTuple):
    """Outcome of :func:`weighted_ransac` (a tuple: ``H, inliers, ok, iterations = result``).

    Attributes:
        homography: (3, 3) src -> dst, H[2, 2] = 1; identity if not ok.
        inliers: (N,) bool, reprojection error of the returned homography below the threshold.
        ok: whether a non-degenerate hypothesis with at least 4 inliers was found.
        iterations: hypotheses evaluated (minimal samples that passed the orientation check).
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


def all_inlier_probability(probs: np.ndarray, inliers: np.ndarray) -> float:
    """Probability that a minimal sample of :func:`sample_minimal_sets` is all inliers.

    A set of 4 distinct matches is drawn with probability proportional to the product of its
    weights, so the probability is e_4(p_I) / e_4(p), e_4 the 4th elementary symmetric
    polynomial (Newton's identities on the power sums of the weights normalised to sum 1). Where
    e_4(p) is lost in rounding (the weight sits on about 4 matches) it is (sum_I p / sum p)^4.

    Args:
        probs: (N,) float64 non-negative weights.
        inliers: (N,) bool.
    """
    total = float(probs.sum())
    if not total > 0.0:
        return 0.0
    return _Weights(probs / total).all_inlier_probability(inliers)


class _Weights:
    """Sampling weights normalised to sum 1, with e_4 of all of them computed once."""

    def __init__(self, p: np.ndarray) -> None:
        self.p = p
        self.uniform = bool(p.min() == p.max())
        self.e4 = 0.0 if self.uniform else _e4(p)

    def all_inlier_probability(self, inliers: np.ndarray) -> float:
        m, n = int(np.count_nonzero(inliers)), len(self.p)
        if self.uniform:  # C(m, 4) / C(n, 4)
            return math.prod(max(m - i, 0) / (n - i) for i in range(SAMPLE_SIZE))
        p_in = self.p[inliers]
        if self.e4 <= 1e-12:
            return min(float(p_in.sum()), 1.0) ** SAMPLE_SIZE
        return min(max(_e4(p_in) / self.e4, 0.0), 1.0)


def _e4(p: np.ndarray) -> float:
    p2 = p * p
    s1, s2, s3, s4 = float(p.sum()), float(p2.sum()), float(p2 @ p), float(p2 @ p2)
    e2 = (s1 * s1 - s2) / 2.0
    e3 = (e2 * s1 - s1 * s2 + s3) / 3.0
    return (e3 * s1 - e2 * s2 + s1 * s3 - s4) / 4.0


# --- randomness and sampling --------------------------------------------------------------------


def _numpy_rng(generator: torch.Generator | None) -> np.random.Generator:
    """numpy's PCG64 seeded by one 63-bit draw of ``generator`` (torch's default if None)."""
    device = generator.device if generator is not None else "cpu"
    seed = int(torch.randint(0, 2**63 - 1, (1,), generator=generator, device=device))
    return np.random.Generator(np.random.PCG64(seed))


class _Sampler:
    """Minimal samples of 4 distinct indices, a 4-set drawn in proportion to its weight product.

    Each sample is 4 draws with replacement (by inverting the cumulative sum of the weights, or
    uniform integers for uniform weights); samples holding an index twice are drawn again. That
    draws a set of 4 distinct matches with probability proportional to the product of their
    weights. The few samples still repeating after 8 redraws (possible only when the weight sits
    on very few matches) are 4 sequential draws without replacement instead (the Gumbel top 4 of
    the log weights), close to but not the same distribution.
    """

    def __init__(self, probs: np.ndarray, rng: np.random.Generator, uniform: bool) -> None:
        self.probs = probs
        self.n = len(probs)
        self.uniform = uniform
        self.rng = rng
        if not uniform:
            self.cdf = np.cumsum(probs)
            self.total = float(self.cdf[-1])
            self.last = int(np.flatnonzero(probs > 0)[-1])  # guards u * total rounding up

    def _draw(self, k: int) -> np.ndarray:
        if self.uniform:
            return self.rng.integers(0, self.n, (k, SAMPLE_SIZE))
        u = self.rng.random((k, SAMPLE_SIZE))
        u *= self.total
        idx = np.searchsorted(self.cdf, u, side="right")
        return np.minimum(idx, self.last, out=idx)

    def __call__(self, num: int) -> np.ndarray:
        idx = self._draw(num)
        for _ in range(8):
            repeats = _has_repeats(idx)
            count = int(np.count_nonzero(repeats))
            if count == 0:
                return idx
            idx[repeats] = self._draw(count)
        repeats = _has_repeats(idx)
        count = int(np.count_nonzero(repeats))
        if count:
            with np.errstate(divide="ignore"):
                log_p = np.log(self.probs)
            keys = log_p - np.log(-np.log(self.rng.random((count, self.n))))
            idx[repeats] = np.argsort(-keys, axis=1, kind="stable")[:, :SAMPLE_SIZE]
        return idx


def _has_repeats(idx: np.ndarray) -> np.ndarray:
    """(K, 4) indices -> (K,) bool, a row holds an index twice."""
    ordered = np.sort(idx, axis=1)
    return (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)


def sample_minimal_sets(
    sample_weights: Tensor, num: int, generator: torch.Generator | None = None
) -> Tensor:
    """``num`` minimal samples of 4 distinct indices, drawn in proportion to ``sample_weights``
    (N,) (at least 4 positive): (num, 4) int64 on the weights' device.

    A set of 4 distinct matches is drawn with probability proportional to the product of their
    weights (for uniform weights: uniformly, as in plain RANSAC); see :class:`_Sampler` for the
    rare exception. The randomness comes from ``generator`` as in :func:`weighted_ransac`.
    """
    probs = sample_weights.detach().double().cpu().numpy()
    sampler = _Sampler(probs, _numpy_rng(generator), bool(probs.min() == probs.max()))
    return torch.from_numpy(sampler(num)).to(sample_weights.device)


# --- minimal solver -----------------------------------------------------------------------------

# The triplets (0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3) of a sample as differences of its 4
# coordinates: columns t and 4 + t of (K, 4) @ _EDGES are p_b - p_a and p_c - p_a of triplet t.
_EDGES = np.zeros((4, 8))
for _t, (_a, _b, _c) in enumerate(((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))):
    _EDGES[_b, _t] += 1.0
    _EDGES[_a, _t] -= 1.0
    _EDGES[_c, 4 + _t] += 1.0
    _EDGES[_a, 4 + _t] -= 1.0
_LAMBDA_SIGN = np.array([1.0, -1.0, 1.0])
_J, _K = [1, 2, 0], [2, 0, 1]  # (i, j, k) cyclic


def _triplet_check(
    xs: np.ndarray, ys: np.ndarray, xd: np.ndarray, yd: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triplet determinants of minimal samples and the checks made on them.

    Args:
        xs, ys, xd, yd: (K, 4) float64 source and destination coordinates, in a frame where the
            points spread over about unit distances (normalised).

    Returns:
        (2K, 4) determinants of the triplets (0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3), source
        rows then destination rows; (K,) bool ``ok``: no three points collinear on either side
        (a determinant at most ``COLLINEAR_TOL``); (K,) bool ``consistent``: ok and each
        triplet keeps, or each flips, its orientation (OpenCV's check).
    """
    k = len(xs)
    ex = np.concatenate([xs, xd]) @ _EDGES
    ey = np.concatenate([ys, yd]) @ _EDGES
    dets = ex[:, :4] * ey[:, 4:] - ex[:, 4:] * ey[:, :4]
    ok = (np.abs(dets) > COLLINEAR_TOL).all(axis=1).reshape(2, k).all(axis=0)
    same = np.abs(np.sign(dets[:k] * dets[k:]).sum(axis=1)) == SAMPLE_SIZE
    return dets, ok, ok & same


def _minimal_np(
    xs: np.ndarray, ys: np.ndarray, xd: np.ndarray, yd: np.ndarray, dets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Homographies through 4 correspondences each, in closed form.

    With p_i = (x_i, y_i, 1) and D_abc = det[p_a p_b p_c], the map of the canonical projective
    basis to a sample is M = [l_0 p_0, l_1 p_1, l_2 p_2], l = (D_123, -D_023, D_013) (up to the
    factor 1 / D_012), and H = M_dst adj(M_src) = sum_i l'_i l_j l_k p'_i (p_j x p_k)^T over the
    cyclic (i, j, k), exact up to rounding.

    Args:
        xs, ys, xd, yd: (K, 4) float64 coordinates (normalised frame).
        dets: (2K, 4) their triplet determinants (:func:`_triplet_check`).

    Returns:
        (K, 3, 3) float64 homographies (unit Frobenius norm, arbitrary sign; meaningless for
        degenerate samples) and (K,) bool: finite and not zero.
    """
    k = len(xs)
    lam = dets[:, [3, 2, 1]] * _LAMBDA_SIGN
    lam_s = lam[:k]
    coeff = lam[k:] * lam_s[:, _J] * lam_s[:, _K]  # (K, 3)
    # rows i: coeff_i (p_j x p_k) of the homogeneous source points, (K, 3 [i], 3 [column])
    xj, yj, xk, yk = xs[:, _J], ys[:, _J], xs[:, _K], ys[:, _K]
    cross = np.stack([yj - yk, xk - xj, xj * yk - xk * yj], axis=-1)
    cross *= coeff[..., None]
    # H[r, c] = sum_i p'_i[r] cross[i, c], p'_i = (xd_i, yd_i, 1)
    hom = np.empty((k, 3, 3))
    hom[:, :2] = np.stack([xd[:, :3], yd[:, :3]], axis=1) @ cross
    hom[:, 2] = cross.sum(axis=1)
    norm = np.sqrt(np.einsum("kij,kij->k", hom, hom))
    finite = norm > 0.0  # False for nan
    hom /= np.where(finite, norm, 1.0)[:, None, None]
    return hom, finite & np.isfinite(norm)


def minimal_homographies(src: Tensor, dst: Tensor) -> tuple[Tensor, Tensor]:
    """Homographies through 4 point correspondences each (the RANSAC hypotheses' solver).

    Solved in closed form in float64, in coordinates centred on and scaled by each sample's own
    spread, so pixel magnitudes do not hurt the conditioning.

    Args:
        src, dst: (K, 4, 2).
    Returns:
        (K, 3, 3) in the input dtype with H[2, 2] = 1 (identity where not ok) and (K,) bool ok:
        False for samples with 3 collinear points on either side, or a non-finite solution.
    """
    s = src.detach().double().cpu().numpy()
    d = dst.detach().double().cpu().numpy()
    cs, ss = _centre_scale(s)
    cd, sd = _centre_scale(d)
    ns, nd = (s - cs[:, None]) * ss[:, None, None], (d - cd[:, None]) * sd[:, None, None]
    coords = ns[..., 0], ns[..., 1], nd[..., 0], nd[..., 1]
    dets, ok, _ = _triplet_check(*coords)
    hom, finite = _minimal_np(*coords, dets)
    ok &= finite
    hom = _to_frame(cd, sd, inverse=True) @ hom @ _to_frame(cs, ss)
    with np.errstate(divide="ignore", invalid="ignore"):
        hom = hom / hom[:, 2:, 2:]
    ok &= np.isfinite(hom).all(axis=(1, 2))
    hom = np.where(ok[:, None, None], hom, np.eye(3))
    return torch.from_numpy(hom).to(src.device, src.dtype), torch.from_numpy(ok).to(src.device)


def _centre_scale(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., M, 2) -> centroid (..., 2) and scale (...) giving a mean distance of sqrt 2."""
    centre = points.mean(axis=-2)
    offset = points - centre[..., None, :]
    spread = np.sqrt(np.einsum("...i,...i->...", offset, offset)).mean(axis=-1)
    return centre, _SQRT2 / np.maximum(spread, 1e-12)


def _to_frame(centre: np.ndarray, scale: np.ndarray | float, inverse: bool = False) -> np.ndarray:
    """(..., 3, 3) T with T p = (p - centre) scale (or its inverse), centre (..., 2)."""
    centre, scale = np.asarray(centre), np.asarray(scale, dtype=np.float64)
    t = np.zeros(centre.shape[:-1] + (3, 3))
    diagonal = 1.0 / scale if inverse else scale
    t[..., 0, 0] = t[..., 1, 1] = diagonal
    t[..., :2, 2] = centre if inverse else -centre * scale[..., None]
    t[..., 2, 2] = 1.0
    return t


# --- scoring and refitting ----------------------------------------------------------------------


class _Problem:
    """One pair's matches, permuted and normalised, with their scoring and refitting.

    The matches are put in a random order (``order``) and each side is centred on its mean and
    scaled to a mean distance of sqrt 2. Inliers are counted in float32, as
    (x' - u w')^2 + (y' - v w')^2 < (t w')^2 (no division; the three terms in one matrix
    product, of each hypothesis's rows with the matches lifted to (p, u p, v p)). Once a best
    model with b inliers is known, the count visits the matches in stages (the first ``STAGES``
    matches of the random order, then all): a hypothesis whose count among the first m is below
    m q - z sqrt(m q (1 - q) (n - m) / (n - 1)), q = b / n, stops there (a bail-out test; the
    count of a hypothesis with b inliers among m random matches is hypergeometric, and the
    bound its normal approximation at z = ``BAIL_OUT_Z``). A hypothesis that would have beaten
    the best is dropped with probability below about 1e-3; the test saves most of the counting
    once a good model is known.
    """

    def __init__(
        self,
        pts: np.ndarray,
        weights: _Weights,
        threshold_px: float,
        fit_weights: np.ndarray | None = None,
    ) -> None:
        """``pts``: (N, 4) float64 (x, y, u, v) pixels, in the random order; the sampling
        ``weights`` and the refits' ``fit_weights`` (N,) (None: the sampling weights) in it."""
        self.fit_p = weights.p if fit_weights is None else fit_weights
        self.centre = pts.mean(axis=0)
        pts -= self.centre
        sq = pts * pts
        spread = np.sqrt(sq[:, [0, 2]] + sq[:, [1, 3]]).mean(axis=0)
        self.s_src, self.s_dst = (_SQRT2 / max(float(v), 1e-12) for v in spread)
        pts *= np.array([self.s_src, self.s_src, self.s_dst, self.s_dst])
        self.pts = pts
        self.n = n = len(pts)
        self.weights = weights
        self.threshold_sq = (threshold_px * self.s_dst) ** 2
        self.threshold = math.sqrt(self.threshold_sq)
        lifted = np.empty((9, n))  # p, u p, v p with p = (x, y, 1)
        lifted[:2] = pts[:, :2].T
        lifted[2] = 1.0
        self.uv = np.ascontiguousarray(pts[:, 2:].T)  # (2, N)
        lifted[3:6] = lifted[:3] * self.uv[0]
        lifted[6:] = lifted[:3] * self.uv[1]
        self.lifted = lifted
        self.lifted32 = lifted.astype(np.float32)
        self.src_h = lifted[:3]
        self.stages = [m for m in STAGES if 2 * m <= n] + [n]

    def samples(self, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        """(K, 4) indices -> their xs, ys, xd, yd, (K, 4) each."""
        return tuple(self.pts[idx].transpose(2, 0, 1))

    def _count(self, rows: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """(K, 3, 9) float32 rows of :meth:`_rows` -> (K,) inliers among the matches lo:hi."""
        k = len(rows)
        out = (rows.reshape(3 * k, 9) @ self.lifted32[:, lo:hi]).reshape(k, 3, hi - lo)
        ex, ey, tw = out[:, 0], out[:, 1], out[:, 2]
        ex *= ex
        ey *= ey
        ex += ey
        tw *= tw
        return (ex < tw).sum(axis=1, dtype=np.int64)

    def _rows(self, hom: np.ndarray) -> np.ndarray:
        """(K, 3, 3) -> (K, 3, 9) float32: against the lifted matches (p, u p, v p), p = (x, y,
        1), they give x' - u w', y' - v w' and t w' (t the threshold), w' = h_2 . p."""
        rows = np.zeros((len(hom), 3, 9), dtype=np.float32)
        rows[:, 0, :3] = hom[:, 0]
        rows[:, 0, 3:6] = rows[:, 1, 6:] = -hom[:, 2]
        rows[:, 1, :3] = hom[:, 1]
        rows[:, 2, :3] = self.threshold * hom[:, 2]
        return rows

    def counts(self, hom: np.ndarray, best: int) -> np.ndarray:
        """(K, 3, 3) -> (K,) inlier counts; below ``best`` for hypotheses that bailed out.

        Stage by stage (a stage whose bound is not positive is merged into the next), each in
        products of about ``COUNT_BLOCK`` hypotheses x matches.
        """
        out = np.zeros(len(hom), dtype=np.int64)
        rows = self._rows(hom)
        floors = [(m, self._floor(best, m)) for m in self.stages[:-1]] if best > 0 else []
        bounds = [(m, f) for m, f in floors if f > 0.0] + [(self.n, 0.0)]
        alive, lo = None, 0
        for hi, floor in bounds:
            step = max(COUNT_BLOCK // (hi - lo), 1)
            if alive is None:
                for s in range(0, len(rows), step):
                    out[s : s + step] += self._count(rows[s : s + step], lo, hi)
            else:
                for s in range(0, len(alive), step):
                    chosen = alive[s : s + step]
                    out[chosen] += self._count(rows[chosen], lo, hi)
            if hi == self.n:
                break
            alive = np.flatnonzero(out >= floor) if alive is None else alive[out[alive] >= floor]
            if len(alive) == 0:
                break
            lo = hi
        return out

    def _floor(self, best: int, m: int) -> float:
        """Fewest inliers among the first m ordered matches a hypothesis goes on with."""
        q = best / self.n
        mean = m * q
        return mean - BAIL_OUT_Z * math.sqrt(mean * (1.0 - q) * (self.n - m) / (self.n - 1))

    def inliers(self, hom: np.ndarray) -> np.ndarray:
        """(3, 3) -> (N,) bool, float64 transfer error below the threshold."""
        mapped = hom @ self.src_h
        w = mapped[2]
        err = mapped[:2] - w * self.uv
        err *= err
        return err[0] + err[1] < self.threshold_sq * (w * w)

    def refit(self, inliers: np.ndarray) -> np.ndarray | None:
        """Weighted DLT of the matches in ``inliers`` (weights: the fit weights), in the
        problem's frame (normalised on all matches, not again on the inliers); unit norm, or
        None where degenerate (the tests of :func:`xspec.registration.estimate.weighted_dlt`).

        With L_n = (p, u p, v p) the lifted match, the two DLT rows are E_1 L_n and E_2 L_n, so
        the normal matrix is E_1 G E_1^T + E_2 G E_2^T with G = sum_n w_n L_n L_n^T.
        """
        w = self.fit_p * inliers
        total = float(w.sum())
        if not total > 1e-300 or total * total < (4.0 - 1e-6) * float(w @ w):
            return None
        gram = (self.lifted * (w / total)) @ self.lifted.T
        normal = _E1 @ gram @ _E1.T + _E2 @ gram @ _E2.T
        return _smallest_eigenvector(normal)

    def to_pixels(self, hom: np.ndarray) -> np.ndarray | None:
        """Normalised-frame (3, 3) -> pixel homography with H[2, 2] = 1, or None."""
        to_dst = _to_frame(self.centre[2:], self.s_dst, inverse=True)
        out = to_dst @ hom @ _to_frame(self.centre[:2], self.s_src)
        if not abs(out[2, 2]) > 1e-12 * math.sqrt(float(np.einsum("ij,ij->", out, out))):
            return None
        out /= out[2, 2]
        return out if np.isfinite(out).all() else None


# the DLT rows of a match against its lifted form L = (p, u p, v p), p = (x, y, 1):
# (0, -p, v p) = _E1 L and (p, 0, -u p) = _E2 L
_E1 = np.zeros((9, 9))
_E2 = np.zeros((9, 9))
for _i in range(3):
    _E1[3 + _i, _i], _E1[6 + _i, 6 + _i] = -1.0, 1.0
    _E2[_i, _i], _E2[6 + _i, 3 + _i] = 1.0, -1.0


def _smallest_eigenvector(
    normal: np.ndarray, rank_tol: float = 1e-6, det_tol: float = 1e-6
) -> np.ndarray | None:
    """(9, 9) DLT normal matrix -> (3, 3) unit-norm solution, or None where the system is
    degenerate (second-smallest eigenvalue below ``rank_tol`` times the largest) or the solution
    singular (|det| at most ``det_tol``), as in :func:`xspec.registration.estimate.weighted_dlt`.
    """
    if not np.isfinite(normal).all():
        return None
    eigvals, eigvecs = np.linalg.eigh(normal)
    if not eigvals[1] > rank_tol * max(eigvals[-1], 1e-300):
        return None
    h = eigvecs[:, 0].reshape(3, 3)
    return h if abs(_det3(h)) > det_tol else None


def _det3(m: np.ndarray) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


# --- torch-side helpers -------------------------------------------------------------------------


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
    """(K, 3, 3), (N, 2), (N, 2) -> (K, N) squared transfer errors (inf where undefined)."""
    mapped = transform_points(homographies.to(src.dtype), src, eps=0.0)  # (K, N, 2)
    diff = mapped.sub_(dst).square_()
    return diff[..., 0].add_(diff[..., 1]).nan_to_num_(nan=torch.inf)


_OPENBLAS: list = []  # numpy's OpenBLAS controllers, found once


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """numpy's OpenBLAS on one thread for the call (its threads spin, and on a busy machine
    contend, for products of a few thousand numbers); its former thread count restored after."""
    if not _OPENBLAS:
        _OPENBLAS.append(ThreadpoolController().select(internal_api="openblas").lib_controllers)
    libs = _OPENBLAS[0]
    before = [lib.get_num_threads() for lib in libs]
    for lib in libs:
        lib.set_num_threads(1)
    try:
        yield
    finally:
        for lib, threads in zip(libs, before, strict=True):
            lib.set_num_threads(threads)


# --- RANSAC -------------------------------------------------------------------------------------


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
    fit_weights: Tensor | None = None,
) -> RansacResult:
    """Homography by LO-RANSAC with minimal samples drawn with probability proportional to
    weights (the algorithm: the module's docstring).

    Each hypothesis is 4 distinct matches drawn in proportion to ``sample_weights``
    (:func:`sample_minimal_sets`) that pass the orientation check, solved exactly; the best has
    the most matches with reprojection error below ``threshold_px``. With ``refine`` each new
    best is locally optimised (the weighted DLT of its inliers, re-scored, repeated while its
    inlier set grows) and the model returned is the weighted DLT of its consensus set. The run
    stops once the confidence is reached for the best's inliers (or at ``max_iters``).

    Args:
        src: (N, 2) source points.
        dst: (N, 2) matched destination points.
        sample_weights: (N,) non-negative sampling weights (e.g. s_K s_K s_M); they also weight
            the local optimisation's DLT.
        threshold_px: inlier threshold on the reprojection error, in pixels.
        confidence: probability of drawing at least one all-inlier sample (adaptive stopping).
        max_iters: most hypotheses evaluated (and at most ``MAX_DRAWS_PER_ITER`` times as many
            minimal samples drawn).
        generator: random source (any device; one seed is drawn from it per call).
        batch_hypotheses: most hypotheses counted between two comparisons with the best (the
            first part has ``FIRST_PART``, the next ones as many as were counted before).
        refine: local optimisation of each new best hypothesis; without it the best minimal
            hypothesis is returned.
        fit_weights: (N,) non-negative weights of the local optimisation's DLT; None: the
            sampling weights. A sharp sampling distribution finds an all-inlier sample sooner,
            but as DLT weights it would let a few matches fix the refit.

    Returns:
        :class:`RansacResult`, on the device and in the dtype of ``src``. Fewer than 4 matches
        with positive finite weight and finite points is a failure; a match with a non-finite
        point is never an inlier.
    """
    n = src.shape[0]
    weights = sample_weights.detach().double().cpu().numpy()
    pts = torch.cat([src.detach(), dst.detach()], dim=1).double().cpu().numpy()
    finite = np.isfinite(pts).all(axis=1)  # matches with a non-finite point are never inliers
    probs = _usable(weights, finite)
    hom, inliers, drawn = None, None, 0
    if n >= SAMPLE_SIZE and np.count_nonzero(probs) >= SAMPLE_SIZE:
        rng = _numpy_rng(generator)
        kept = np.flatnonzero(finite)
        order = kept[rng.permutation(len(kept))]
        probs = probs[order]
        fit = None
        if fit_weights is not None:
            fit = _usable(fit_weights.detach().double().cpu().numpy(), finite)[order]
            fit = fit / max(float(fit.sum()), 1e-300)
        with _one_blas_thread():
            weights_ = _Weights(probs / probs.sum())
            problem = _Problem(pts[order], weights_, float(threshold_px), fit)
            sampler = _Sampler(probs, rng, weights_.uniform)
            hom, inliers, drawn = _run(
                problem, sampler, confidence, int(max_iters), max(int(batch_hypotheses), 1), refine
            )
        if hom is not None:
            unpermuted = np.zeros(n, dtype=bool)
            unpermuted[order] = inliers
            return RansacResult(
                torch.from_numpy(hom).to(src.device, src.dtype),
                torch.from_numpy(unpermuted).to(src.device),
                True,
                drawn,
            )
    eye = torch.eye(3, dtype=src.dtype, device=src.device)
    return RansacResult(eye, torch.zeros(n, dtype=torch.bool, device=src.device), False, drawn)


def _usable(weights: np.ndarray, finite: np.ndarray) -> np.ndarray:
    """(N,) weights -> the same, 0 where not positive and finite or the match's point is not."""
    return np.where(finite & np.isfinite(weights) & (weights > 0), weights, 0.0)


def _run(
    problem: _Problem,
    sampler: _Sampler,
    confidence: float,
    max_iters: int,
    batch: int,
    refine: bool,
) -> tuple[np.ndarray | None, np.ndarray | None, int]:
    """The RANSAC loop -> (pixel H or None, inliers in the problem's order, hypotheses)."""
    best_count, best_h, best_inliers, best_fit = 0, None, None, None
    needed, drawn, raw = max_iters, 0, 0
    raw_cap, round_size = MAX_DRAWS_PER_ITER * max_iters, FIRST_BATCH
    while drawn < needed and raw < raw_cap:
        idx = sampler(min(round_size, raw_cap - raw))
        raw += len(idx)
        round_size = min(2 * round_size, ROUND_MAX)
        coords = problem.samples(idx)
        dets, _, consistent = _triplet_check(*coords)
        coords = [c[consistent] for c in coords]
        hyps, finite = _minimal_np(*coords, dets[np.tile(consistent, 2)])
        hyps = hyps[finite]
        start = 0
        while start < len(hyps) and drawn < needed:
            # parts grow with the hypotheses seen, so that a good first model prunes the rest
            size = min(batch, max(FIRST_PART, drawn), needed - drawn)
            part = hyps[start : start + size]
            start += size
            drawn += len(part)
            counts = problem.counts(part, best_count)
            j = int(np.argmax(counts))
            if counts[j] <= best_count:
                continue
            hom, inliers, fitted_on = part[j], problem.inliers(part[j]), None
            count = int(np.count_nonzero(inliers))
            if refine:
                hom, inliers, count, fitted_on = _local_optimisation(problem, hom, inliers, count)
            if count > best_count:
                best_count, best_h, best_inliers, best_fit = count, hom, inliers, fitted_on
                p_good = problem.weights.all_inlier_probability(inliers)
                bound = ransac_iterations(p_good**0.25, confidence)
                needed = int(math.ceil(min(bound, float(max_iters))))
    if best_count < SAMPLE_SIZE:
        return None, None, drawn
    if refine and (best_fit is None or not np.array_equal(best_fit, best_inliers)):
        # the model returned is the weighted DLT of its consensus set, even where that loses
        # an inlier or two to the exact fit of a minimal sample (its inliers then follow it)
        polished = problem.refit(best_inliers)
        if polished is not None:
            inliers = problem.inliers(polished)
            if np.count_nonzero(inliers) >= SAMPLE_SIZE:
                best_h, best_inliers = polished, inliers
    return problem.to_pixels(best_h), best_inliers, drawn


def _local_optimisation(
    problem: _Problem, hom: np.ndarray, inliers: np.ndarray, count: int
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray | None]:
    """Refit by the weighted DLT of the inliers and re-score, while the inlier set grows.

    Returns the model, its inliers and their count, and the set the model was fitted to (None
    for the minimal hypothesis itself).
    """
    fitted_on = None
    for _ in range(LO_ITERS):
        if count < SAMPLE_SIZE:
            break
        refit = problem.refit(inliers)
        if refit is None:
            break
        new = problem.inliers(refit)
        new_count = int(np.count_nonzero(new))
        if new_count < count:
            break
        grew = new_count > count
        hom, inliers, count, fitted_on = refit, new, new_count, inliers
        if not grew:
            break
    return hom, inliers, count, fitted_on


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
    fit_weights: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`weighted_ransac` for each pair of a batch, each with its own generator seeded by
    ``seed``, so a pair's result does not depend on its position in the batch.

    Args:
        src, dst: (B, N, 2).
        sample_weights: (B, N).
        fit_weights: (B, N) weights of the local optimisation's DLT; None: ``sample_weights``.

    Returns:
        (B, 3, 3) homographies, (B, N) bool inliers, (B,) bool ok, (B,) int64 iterations.
    """
    results = []
    fits = [None] * len(src) if fit_weights is None else fit_weights
    for s, d, w, f in zip(src, dst, sample_weights, fits, strict=True):
        generator = torch.Generator(device=src.device).manual_seed(seed)
        results.append(
            weighted_ransac(
                s,
                d,
                w,
                threshold_px,
                confidence,
                max_iters,
                generator,
                batch_hypotheses,
                refine=refine,
                fit_weights=f,
            )
        )
    device = src.device
    return (
        torch.stack([r.homography for r in results]),
        torch.stack([r.inliers for r in results]),
        torch.tensor([r.ok for r in results], dtype=torch.bool, device=device),
        torch.tensor([r.iterations for r in results], dtype=torch.int64, device=device),
    )


# --- OpenCV's estimators ------------------------------------------------------------------------


class HomographyResult(NamedTuple):
    """Outcome of :func:`opencv_homography` and :func:`robust_homography`.

    Attributes:
        homography: (3, 3) float64 src -> dst, H[2, 2] = 1; None on failure.
        inliers: (N,) bool, the estimator's inlier mask in the caller's order (all False on
            failure).
        reason: "" on success, else why it failed.
    """

    homography: np.ndarray | None
    inliers: np.ndarray
    reason: str


def _usac_params(
    estimator: str, threshold: float, confidence: float, max_iters: int, seed: int
) -> cv2.UsacParams:
    params = cv2.UsacParams()
    for key, value in _USAC[estimator].items():
        setattr(params, key, value)
    params.threshold = float(threshold)
    params.confidence = float(confidence)
    params.maxIterations = int(max_iters)
    params.randomGeneratorState = int(seed)
    params.isParallel = False  # one thread: the result depends on the seed alone
    return params


def opencv_homography(
    src: np.ndarray,
    dst: np.ndarray,
    estimator: str = "opencv_ransac",
    threshold: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    seed: int | None = 0,
    quality: np.ndarray | None = None,
) -> HomographyResult:
    """A homography by one of OpenCV's robust estimators (:data:`OPENCV_ESTIMATORS`).

    ``opencv_ransac``: ``cv2.findHomography(..., cv2.RANSAC)`` with ``cv2.setRNGSeed(seed)``
    right before (None leaves OpenCV's generator as it is) and its Levenberg-Marquardt refinement
    on the inliers. (OpenCV 5.1's RANSAC does not draw from that generator: its result is the
    same for every seed, and reproducible.) ``magsac`` / ``prosac``: USAC with
    ``cv2.USAC_MAGSAC``'s / ``cv2.USAC_PROSAC``'s settings, its generator started at ``seed``
    (None: 0), single-threaded. PROSAC draws its first samples from the points of highest
    ``quality`` (None: the given order is the ranking).
    A hard input (too few or degenerate points, no consensus) never raises: it is a failure
    with a reason.

    Args:
        src, dst: (N, 2) finite points (x, y) in pixels.
        estimator: one of :data:`OPENCV_ESTIMATORS`.
        threshold: inlier threshold on the reprojection error, in pixels.
        confidence: in (0, 1).
        max_iters: most iterations.
        seed: the generator's seed.
        quality: (N,) higher first, for ``prosac`` (ties keep the given order).

    Returns:
        :class:`HomographyResult`.
    """
    if estimator not in OPENCV_ESTIMATORS:
        raise ValueError(f"estimator {estimator!r} is not one of {OPENCV_ESTIMATORS}")
    src = np.ascontiguousarray(np.asarray(src, np.float64).reshape(-1, 2))
    dst = np.ascontiguousarray(np.asarray(dst, np.float64).reshape(-1, 2))
    n = len(src)
    none = np.zeros(n, dtype=bool)
    if n < SAMPLE_SIZE:
        return HomographyResult(None, none, f"fewer than {SAMPLE_SIZE} points ({n})")
    order = None
    if estimator == "prosac" and quality is not None:
        order = np.argsort(-np.asarray(quality, np.float64), kind="stable")
        src, dst = src[order], dst[order]
    try:
        if estimator == "opencv_ransac":
            if seed is not None:
                cv2.setRNGSeed(int(seed))
            H, mask = cv2.findHomography(
                src.reshape(-1, 1, 2),
                dst.reshape(-1, 1, 2),
                cv2.RANSAC,
                ransacReprojThreshold=float(threshold),
                maxIters=int(max_iters),
                confidence=float(confidence),
            )
        else:
            params = _usac_params(estimator, threshold, confidence, max_iters, seed or 0)
            H, mask = cv2.findHomography(src, dst, params)
    except cv2.error as err:  # degenerate input OpenCV refuses rather than fails on
        return HomographyResult(None, none, f"findHomography failed: {err.err}")
    if H is None or mask is None or np.size(H) != 9:
        return HomographyResult(None, none, "RANSAC found no model")
    H = np.asarray(H, np.float64).reshape(3, 3)
    if not np.isfinite(H).all() or abs(H[2, 2]) < 1e-12 or abs(np.linalg.det(H)) < 1e-12:
        return HomographyResult(None, none, "degenerate homography")
    inliers = np.asarray(mask).reshape(-1).astype(bool)
    if order is not None:
        unpermuted = np.zeros(n, dtype=bool)
        unpermuted[order] = inliers
        inliers = unpermuted
    return HomographyResult(H / H[2, 2], inliers, "")


def robust_homography(
    src: np.ndarray,
    dst: np.ndarray,
    estimator: str = "opencv_ransac",
    threshold: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    seed: int | None = 0,
    quality: np.ndarray | None = None,
) -> HomographyResult:
    """A homography from (N, 2), (N, 2) finite matched points by any of :data:`ESTIMATORS`:
    :func:`opencv_homography`, or (``lo_ransac``) :func:`weighted_ransac` with uniform weights
    (its model the DLT of its consensus set; generator seeded with ``seed``, None: 0). The
    classical pipeline's estimate; ``quality`` (higher first) only orders PROSAC's samples."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator {estimator!r} is not one of {ESTIMATORS}")
    if estimator != "lo_ransac":
        return opencv_homography(
            src, dst, estimator, threshold, confidence, max_iters, seed, quality
        )
    src_t = torch.from_numpy(np.asarray(src, np.float64).reshape(-1, 2))
    dst_t = torch.from_numpy(np.asarray(dst, np.float64).reshape(-1, 2))
    generator = torch.Generator().manual_seed(0 if seed is None else int(seed))
    ones = torch.ones(len(src_t), dtype=torch.float64)
    result = weighted_ransac(
        src_t, dst_t, ones, float(threshold), float(confidence), int(max_iters), generator
    )
    none = np.zeros(len(src_t), dtype=bool)
    if not result.ok:
        return HomographyResult(None, none, "RANSAC found no model")
    H = result.homography.numpy()
    if not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-12:
        return HomographyResult(None, none, "degenerate homography")
    return HomographyResult(H / H[2, 2], result.inliers.numpy(), "")


def _inliers_np(hom: np.ndarray, pts: np.ndarray, threshold: float) -> np.ndarray:
    """(3, 3), (N, 4) (x, y, u, v) -> (N,) bool, as :meth:`_Problem.inliers` counts, in pixels:
    (x' - u w')^2 + (y' - v w')^2 < (t w')^2; False for a non-finite match."""
    with np.errstate(invalid="ignore", over="ignore"):
        mapped = hom @ np.stack([pts[:, 0], pts[:, 1], np.ones(len(pts))])
        w = mapped[2]
        err = (mapped[0] - w * pts[:, 2]) ** 2 + (mapped[1] - w * pts[:, 3]) ** 2
        return np.nan_to_num(err, nan=np.inf) < threshold**2 * (w * w)


def opencv_ransac_batch(
    src: Tensor,
    dst: Tensor,
    sample_weights: Tensor,
    threshold_px: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    seed: int = 0,
    estimator: str = "magsac",
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`weighted_ransac_batch`'s contract with one of OpenCV's estimators.

    OpenCV's estimators do not weigh their samples: each pair's estimator sees the matches with
    positive, finite sampling weight and finite points (PROSAC in descending order of the
    weight, so the heaviest are sampled first), and the inliers returned are those of the
    returned homography among all matches, at ``threshold_px`` (the same test as
    :func:`weighted_ransac`'s). A pair with fewer than 4 such matches, or 4 inliers, fails.
    The seed is each pair's own, so a pair's result does not depend on its position.

    Args:
        src, dst: (B, N, 2).
        sample_weights: (B, N).
        estimator: one of :data:`OPENCV_ESTIMATORS`.

    Returns:
        (B, 3, 3) homographies (identity where not ok), (B, N) bool inliers, (B,) bool ok, and
        (B,) int64 zeros (OpenCV does not report its iterations).
    """
    batch, n = src.shape[:2]
    device, dtype = src.device, src.dtype
    homs = np.tile(np.eye(3), (batch, 1, 1))
    inliers = np.zeros((batch, n), dtype=bool)
    ok = np.zeros(batch, dtype=bool)
    pts_all = torch.cat([src.detach(), dst.detach()], dim=-1).double().cpu().numpy()
    weights_all = sample_weights.detach().double().cpu().numpy()
    for b in range(batch):
        pts = pts_all[b]
        usable = np.flatnonzero(_usable(weights_all[b], np.isfinite(pts).all(axis=1)) > 0)
        if len(usable) < SAMPLE_SIZE:
            continue
        result = opencv_homography(
            pts[usable, :2], pts[usable, 2:], estimator, threshold_px, confidence, max_iters,
            seed, quality=weights_all[b, usable],
        )  # fmt: skip
        if result.homography is None:
            continue
        found = _inliers_np(result.homography, pts, float(threshold_px))
        if np.count_nonzero(found) >= SAMPLE_SIZE:
            homs[b], inliers[b], ok[b] = result.homography, found, True
    return (
        torch.from_numpy(homs).to(device, dtype),
        torch.from_numpy(inliers).to(device),
        torch.from_numpy(ok).to(device),
        torch.zeros(batch, dtype=torch.int64, device=device),
    )
