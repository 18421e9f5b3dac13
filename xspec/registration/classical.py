"""The classical registration pipeline: mutual nearest neighbours, RANSAC, LM refinement.

Used for every feature method (handcrafted and learned): discrete keypoints and descriptors of a
source and a target image in, a source -> target homography (or a recorded failure) out.
OpenCV's ``findHomography`` with ``cv2.RANSAC`` does both the robust estimate and the
Levenberg-Marquardt refinement of the reprojection error on the RANSAC inliers; the
``estimator`` setting picks OpenCV's MAGSAC++ or PROSAC, or the project's LO-RANSAC, instead.

Shapes: N source and K target keypoints, D descriptor size (bytes for binary descriptors),
M matches. Points are (x, y) pixels; homographies map source pixels to target pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from xspec.methods.base import Features
from xspec.params import RansacParams
from xspec.registration.interface import PIPELINES, Estimate
from xspec.registration.ransac import ESTIMATORS, robust_homography

MIN_MATCHES = 4  # a homography has 8 degrees of freedom: four point correspondences


@dataclass(frozen=True)
class ClassicalResult:
    """Outcome of :func:`classical_register` on one pair.

    Attributes:
        homography: (3, 3) float64 source -> target, ``H[2, 2] == 1``; None on failure.
        ok: whether a homography was estimated.
        reason: "" on success, else why it failed.
        matches: (M, 2) int64 (source index, target index) of the mutual nearest neighbours,
            sorted by source index.
        distances: (M,) float64 descriptor distances of those matches (L2, or Hamming bits).
        inliers: (M,) bool RANSAC inliers (all False on failure).
    """

    homography: np.ndarray | None
    ok: bool
    reason: str
    matches: np.ndarray
    distances: np.ndarray
    inliers: np.ndarray

    @property
    def n_matches(self) -> int:
        return len(self.matches)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def _empty_matches() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 2), np.int64), np.zeros(0, np.float64)


def _check_descriptors(desc: np.ndarray, binary: bool, name: str) -> np.ndarray:
    desc = np.asarray(desc)
    if desc.ndim != 2:
        raise ValueError(f"{name}: expected (N, D) descriptors, got shape {desc.shape}")
    if binary:
        if desc.dtype != np.uint8:
            raise ValueError(f"{name}: binary descriptors must be packed uint8, got {desc.dtype}")
        return np.ascontiguousarray(desc)
    return np.ascontiguousarray(desc, dtype=np.float32)


def _l2_error_bound(query: torch.Tensor, train: torch.Tensor) -> float:
    """A bound on how far two candidates' squared distances, as :func:`_nearest_l2`'s float32
    product and as OpenCV's float32 kernel compute them, can be misordered (query and train
    (N, D), (K, D) float32; the bound is in squared-distance units).

    Standard rounding bounds with gamma_n = n u / (1 - n u), u = 2^-24: the product's score
    q.t - |t|^2 / 2 is off by at most gamma_(D+1) (|q| |t| + |t|^2), twice that in squared
    distance; OpenCV's sum of D squared differences by gamma_(D+2) (|q| + |t|)^2. Two
    candidates whose computed gap exceeds twice the sum of both are ordered alike by both;
    the factor 4 is margin.
    """
    u = 2.0**-24
    d = query.shape[1]

    def gamma(n: int) -> float:
        return n * u / (1 - n * u)

    q = float(query.norm(dim=1).max()) if len(query) else 0.0
    t = float(train.norm(dim=1).max()) if len(train) else 0.0
    ours = 2 * gamma(d + 1) * (q * t + t * t)
    opencv = gamma(d + 2) * (q + t) ** 2
    return 4 * 2 * (ours + opencv)


def _nearest_l2(query: np.ndarray, train: np.ndarray, block: int = 1024) -> np.ndarray:
    """Each query's nearest train descriptor (L2), exactly as OpenCV's BFMatcher finds it.

    One float32 matrix product per block of queries ranks the train rows by
    ``q.t - |t|^2 / 2`` (half the negated squared distance, up to a per-query constant), as
    the augmented columns ``[q, 1] . [t, -|t|^2 / 2]``. Where the best two scores lie closer
    than :func:`_l2_error_bound` allows to order them (ties among them), OpenCV's own distance
    kernel (``cv2.batchDistance``, which BFMatcher calls) decides the row, so the result is
    BFMatcher's, its first-index tie-breaking included (``benchmarks/speed.py`` section 6:
    about half BFMatcher's time for 4096 x 4096 64-D descriptors on 2 cores).

    Args:
        query: (N, D) float32, finite.
        train: (K, D) float32, finite, K >= 1.
        block: query rows per product (bounds memory to block x K floats).

    Returns:
        (N,) int64 train indices.
    """
    if len(train) == 1:
        return np.zeros(len(query), np.int64)
    q, t = torch.from_numpy(query), torch.from_numpy(train)
    q_aug = torch.cat([q, torch.ones(len(q), 1)], dim=1)
    t_aug = torch.cat([t, -0.5 * (t * t).sum(dim=1, keepdim=True)], dim=1)
    tolerance = _l2_error_bound(q, t)
    nearest = np.empty(len(query), np.int64)
    for start in range(0, len(query), block):
        top = (q_aug[start : start + block] @ t_aug.T).topk(2, dim=1)
        nearest[start : start + len(top.indices)] = top.indices[:, 0].numpy()
        gap = 2.0 * (top.values[:, 0] - top.values[:, 1])  # squared-distance units
        for row in (torch.nonzero(gap <= tolerance).flatten() + start).tolist():
            _, index = cv2.batchDistance(
                query[row : row + 1], train, cv2.CV_32F, normType=cv2.NORM_L2, K=1
            )
            nearest[row] = int(index[0, 0])
    return nearest


def _opencv_l2(query: np.ndarray, train: np.ndarray) -> np.ndarray:
    """(M, D), (M, D) float32 -> (M,) float64 row-wise L2 distances by OpenCV's kernel, the
    values BFMatcher reports (bit for bit)."""
    out = np.empty(len(query), np.float64)
    for i in range(len(query)):
        dist, _ = cv2.batchDistance(
            query[i : i + 1], train[i : i + 1], cv2.CV_32F, normType=cv2.NORM_L2, K=1
        )
        out[i] = dist[0, 0]
    return out


def _opencv_mutual(
    desc_s: np.ndarray, desc_t: np.ndarray, binary: bool
) -> tuple[np.ndarray, np.ndarray]:
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING if binary else cv2.NORM_L2, crossCheck=True)
    found = matcher.match(desc_s, desc_t)
    if not found:
        return _empty_matches()
    matches = np.array([(m.queryIdx, m.trainIdx) for m in found], np.int64)
    distances = np.array([m.distance for m in found], np.float64)
    order = np.argsort(matches[:, 0], kind="stable")
    return matches[order], distances[order]


def mutual_nearest_neighbours(
    desc_s: np.ndarray, desc_t: np.ndarray, binary: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of descriptors that are each other's nearest neighbour.

    The result is OpenCV's ``BFMatcher(crossCheck=True)``'s. Binary descriptors go through
    BFMatcher; float descriptors through :func:`_nearest_l2` both ways (the same matches and
    the same distances, bit for bit, in about half the time for XFeat's 4096 keypoints),
    or through BFMatcher when they are not finite or torch's float32 products may round to
    less than float32 (``torch.set_float32_matmul_precision`` other than "highest").

    Args:
        desc_s: (N, D) source descriptors: float (L2 distance) or, with ``binary``, packed uint8
            bit strings as ORB's (Hamming distance).
        desc_t: (K, D) target descriptors, same kind and D.
        binary: Hamming instead of L2.

    Returns:
        (M, 2) int64 (source, target) indices sorted by source index, and (M,) float64
        distances (L2 norm, not squared; Hamming: number of differing bits).
    """
    desc_s = _check_descriptors(desc_s, binary, "desc_s")
    desc_t = _check_descriptors(desc_t, binary, "desc_t")
    if len(desc_s) == 0 or len(desc_t) == 0:
        return _empty_matches()
    if desc_s.shape[1] != desc_t.shape[1]:
        raise ValueError(
            f"descriptor sizes differ: source {desc_s.shape[1]}, target {desc_t.shape[1]}"
        )
    exact_products = torch.get_float32_matmul_precision() == "highest"  # the bound's premise
    finite = np.isfinite(desc_s).all() and np.isfinite(desc_t).all()
    if binary or not finite or not exact_products:
        return _opencv_mutual(desc_s, desc_t, binary)
    forward = _nearest_l2(desc_s, desc_t)
    backward = _nearest_l2(desc_t, desc_s)
    source = np.flatnonzero(backward[forward] == np.arange(len(desc_s)))
    if len(source) == 0:
        return _empty_matches()
    matches = np.stack([source, forward[source]], axis=1)
    return matches, _opencv_l2(desc_s[source], desc_t[forward[source]])


def _check_keypoints(kp: np.ndarray, desc: np.ndarray, name: str) -> np.ndarray:
    kp = np.asarray(kp, dtype=np.float64)
    if kp.size == 0:
        kp = kp.reshape(0, 2)
    if kp.ndim != 2 or kp.shape[1] != 2:
        raise ValueError(f"{name}: expected (N, 2) (x, y) keypoints, got shape {kp.shape}")
    if len(kp) != len(desc):
        raise ValueError(f"{name}: {len(kp)} keypoints but {len(desc)} descriptors")
    return kp


def _failure(reason: str, matches: np.ndarray, distances: np.ndarray) -> ClassicalResult:
    return ClassicalResult(None, False, reason, matches, distances, np.zeros(len(matches), bool))


def classical_register(
    kp_s: np.ndarray,
    desc_s: np.ndarray,
    kp_t: np.ndarray,
    desc_t: np.ndarray,
    binary: bool = False,
    ransac_threshold: float = 3.0,
    confidence: float = 0.999,
    max_iters: int = 2000,
    seed: int | None = 0,
    estimator: str = "opencv_ransac",
) -> ClassicalResult:
    """Register a source image onto a target from their discrete features.

    Mutual nearest-neighbour matching, then (``opencv_ransac``, the default)
    ``cv2.findHomography`` with RANSAC (reprojection threshold in target pixels) and
    Levenberg-Marquardt refinement on the inliers, or another estimator: OpenCV's MAGSAC++ or
    PROSAC (its samples drawn first among the matches of smallest descriptor distance), or the
    project's LO-RANSAC with uniform weights (``lo_ransac``;
    :func:`xspec.registration.ransac.robust_homography`). A hard pair
    (too few keypoints or matches, no consensus, a degenerate model) never raises: it returns
    ``ok=False`` with a reason. Malformed inputs (wrong shapes, counts or dtypes) do raise.

    Args:
        kp_s: (N, 2) source keypoints (x, y) in pixels.
        desc_s: (N, D) source descriptors (float, or packed uint8 with ``binary``).
        kp_t: (K, 2) target keypoints.
        desc_t: (K, D) target descriptors.
        binary: Hamming matching (ORB) instead of L2.
        ransac_threshold: RANSAC inlier threshold in pixels.
        confidence: RANSAC confidence, in (0, 1).
        max_iters: largest number of RANSAC iterations.
        seed: OpenCV's RNG seed set right before RANSAC; None leaves OpenCV's RNG as it is
            (OpenCV 5.1's RANSAC does not draw from it: reproducible, and the same for every
            seed). USAC and LO-RANSAC: their generator's seed; None: 0.
        estimator: ``opencv_ransac``, ``magsac``, ``prosac`` or ``lo_ransac``
            (:data:`xspec.registration.ransac.ESTIMATORS`).

    Returns:
        :class:`ClassicalResult`.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator {estimator!r} is not one of {ESTIMATORS}")
    desc_s = _check_descriptors(desc_s, binary, "desc_s")
    desc_t = _check_descriptors(desc_t, binary, "desc_t")
    kp_s = _check_keypoints(kp_s, desc_s, "kp_s")
    kp_t = _check_keypoints(kp_t, desc_t, "kp_t")
    matches, distances = mutual_nearest_neighbours(desc_s, desc_t, binary)
    if len(matches) < MIN_MATCHES:
        return _failure(
            f"fewer than {MIN_MATCHES} matches ({len(matches)}; "
            f"{len(kp_s)} source, {len(kp_t)} target keypoints)",
            matches,
            distances,
        )
    src = kp_s[matches[:, 0]].reshape(-1, 1, 2)
    dst = kp_t[matches[:, 1]].reshape(-1, 1, 2)
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        return _failure("non-finite keypoint coordinates", matches, distances)
    found = robust_homography(
        src.reshape(-1, 2), dst.reshape(-1, 2), estimator, ransac_threshold, confidence,
        max_iters, seed, quality=-distances,
    )  # fmt: skip
    if found.homography is None:
        return _failure(found.reason, matches, distances)
    return ClassicalResult(found.homography, True, "", matches, distances, found.inliers)


@PIPELINES.register("classical", settings=RansacParams, needs_dense=False)
class Classical:
    """The classical pipeline (every method): :func:`classical_register` with ``settings``.

    Args:
        settings: ``evaluate.classical`` (estimator, RANSAC threshold, confidence, iterations,
            seed).
    """

    def __init__(self, settings: RansacParams | None = None) -> None:
        self.settings = settings or RansacParams()

    def __call__(self, source: Features, target: Features, image_size: tuple[int, int]) -> Estimate:
        """Discrete features of both images -> :class:`Estimate` with matches and distances."""
        r = self.settings
        result = classical_register(
            source.keypoints, source.descriptors, target.keypoints, target.descriptors,
            source.binary, r.threshold, r.confidence, r.max_iters, r.seed, r.estimator,
        )  # fmt: skip
        kp_s = np.asarray(source.keypoints).reshape(-1, 2)
        kp_t = np.asarray(target.keypoints).reshape(-1, 2)
        return Estimate(
            homography=result.homography,
            reason=result.reason,
            src_points=kp_s[result.matches[:, 0]],
            dst_points=kp_t[result.matches[:, 1]],
            inliers=result.inliers,
            matches=result.matches,
            distances=result.distances,
        )
