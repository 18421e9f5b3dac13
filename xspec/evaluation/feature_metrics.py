"""Per-pair feature metrics of the classical pipeline, as SuperPoint and MultiPoint compute them.

Per pair: repeatability, matching score, mean matching accuracy (MMA), the correctness of
each match and the number of ground-truth correspondences (mAP's recall denominator).
Aggregates over pairs (means, mAP of the matches ranked by descriptor distance, success rates of
the ACE) are defined once, in SQL (``reports/sql/views.sql``). Every distance threshold is an
argument.

Definitions (source image s, target image t of the same size, ground truth H mapping s -> t):

- **Common valid area.** A source keypoint counts if ``H q_s`` lies inside the target image, a
  target keypoint if ``H^-1 q_t`` lies inside the source image (:func:`points_inside`: rounds
  to a pixel of the image).
- **Repeatability** (SuperPoint's ``compute_repeatability``): a counted source keypoint is
  repeated if some target detection lies within ``threshold`` of ``H q_s``; a counted target
  keypoint is repeated if some warped source detection ``H q_s`` lies within ``threshold`` of
  it. Both distances are measured in the target image, as SuperPoint does (MultiPoint's
  ``compute_repeatability_multispectral`` measures the target keypoints' distances in the source
  image instead). Repeatability = (repeated_s + repeated_t) / (counted_s + counted_t); nan if
  nothing is counted.
- **Correct match**: ``||H q_s - q_t|| <= threshold`` (target pixels).
- **Matching score** (SuperPoint's ``compute_matching_score``, both directions averaged):
  ``(correct / counted_s + correct / counted_t) / 2``, i.e. correct matches divided by the
  detections in the shared view, averaged over the two images. With mutual nearest neighbours
  and every error measured in target pixels (SuperPoint's frame) the correct matches are the
  same in both directions; MultiPoint's m-score judges the target -> source direction in source
  pixels (the ``correct_source`` of the score rows) instead.
- **MMA**: correct / reported matches.
- **Ground-truth correspondences** (MultiPoint's ``n_gt_optical`` / ``n_gt_thermal`` in
  ``compute_descriptor_metrics``, ethz-asl/multipoint ``multipoint/utils/evaluation.py``):
  for the direction s -> t, the source keypoints with some target detection within
  ``threshold`` of ``H q_s`` (target pixels); for t -> s, the target keypoints with some source
  detection within ``threshold`` of ``H^-1 q_t`` (source pixels). Every detection counts, with
  no common-view filter (as MultiPoint): :func:`correspondences`.
- **Correct match of the direction t -> s**: ``||H^-1 q_t - q_s|| <= threshold`` (source
  pixels), i.e. :func:`correct_matches` with the images' roles swapped. A mutual nearest
  neighbour is the same match, with the same descriptor distance, in both directions; only the
  frame its error is measured in differs.
- **mAP** (MultiPoint's): the area under the interpolated precision-recall curve of all matches
  of the test set ranked by descriptor distance, recall over the ground-truth
  correspondences, averaged over the two directions; defined in ``reports/sql/views.sql``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from xspec.data.homography import points_inside
from xspec.geometry import transform_points_np


def _points(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.size == 0:
        return points.reshape(0, 2)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"{name}: expected (N, 2) (x, y) points, got shape {points.shape}")
    return points


def _nearest_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 2), (K, 2) -> (N,) distance from each point of a to its nearest finite point of b
    (inf if there is none, or if the point of a is not finite).

    A k-d tree (scipy's ``cKDTree``): O((N + K) log K) instead of the N x K differences, the
    same exact Euclidean distances (no |a|^2 + |b|^2 - 2ab shortcut).
    """
    out = np.full(len(a), np.inf)
    b = b[np.isfinite(b).all(axis=1)]
    finite = np.isfinite(a).all(axis=1)
    if len(b) and finite.any():
        out[finite], _ = cKDTree(b).query(a[finite], k=1)
    return out


def shared_view(
    kp_s: np.ndarray, kp_t: np.ndarray, H: np.ndarray, image_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Which keypoints lie in the common valid area of the two images.

    Args:
        kp_s: (N, 2) source keypoints (x, y).
        kp_t: (K, 2) target keypoints (x, y).
        H: (3, 3) ground truth source -> target.
        image_size: (H, W) of both images.

    Returns:
        (N,) bool: ``H q_s`` inside the target; (K,) bool: ``H^-1 q_t`` inside the source.
    """
    kp_s, kp_t = _points(kp_s, "kp_s"), _points(kp_t, "kp_t")
    H = np.asarray(H, np.float64)
    inside_s = points_inside(transform_points_np(H, kp_s), image_size)
    inside_t = points_inside(transform_points_np(np.linalg.inv(H), kp_t), image_size)
    return inside_s, inside_t


def repeatability(
    kp_s: np.ndarray,
    kp_t: np.ndarray,
    H: np.ndarray,
    image_size: tuple[int, int],
    threshold: float = 3.0,
) -> float:
    """Share of detections in the common valid area with a counterpart within ``threshold`` px.

    Args:
        kp_s: (N, 2) source keypoints (x, y).
        kp_t: (K, 2) target keypoints (x, y).
        H: (3, 3) ground truth source -> target.
        image_size: (H, W) of both images.
        threshold: largest distance in target pixels to a counterpart.

    Returns:
        (repeated_s + repeated_t) / (counted_s + counted_t), nan if no keypoint is counted. A
        counterpart may be any detection of the other image, counted or not (as SuperPoint).
    """
    kp_s, kp_t = _points(kp_s, "kp_s"), _points(kp_t, "kp_t")
    inside_s, inside_t = shared_view(kp_s, kp_t, H, image_size)
    n = int(inside_s.sum() + inside_t.sum())
    if n == 0:
        return float("nan")
    warped_s = transform_points_np(np.asarray(H, np.float64), kp_s)
    finite_s = warped_s[np.isfinite(warped_s).all(axis=1)]
    repeated_s = _nearest_distance(warped_s[inside_s], kp_t) <= threshold
    repeated_t = _nearest_distance(kp_t[inside_t], finite_s) <= threshold
    return float((repeated_s.sum() + repeated_t.sum()) / n)


def correct_matches(
    kp_s: np.ndarray,
    kp_t: np.ndarray,
    matches: np.ndarray,
    H: np.ndarray,
    threshold: float = 3.0,
) -> np.ndarray:
    """Whether each match agrees with the ground truth: ``||H q_s - q_t|| <= threshold``.

    Args:
        kp_s: (N, 2) source keypoints (x, y).
        kp_t: (K, 2) target keypoints (x, y).
        matches: (M, 2) int (source index, target index).
        H: (3, 3) ground truth source -> target.
        threshold: largest reprojection error in target pixels.

    Returns:
        (M,) bool (False for a source point H maps to infinity).
    """
    kp_s, kp_t = _points(kp_s, "kp_s"), _points(kp_t, "kp_t")
    matches = np.asarray(matches, np.int64).reshape(-1, 2)
    if len(matches) == 0:
        return np.zeros(0, bool)
    projected = transform_points_np(np.asarray(H, np.float64), kp_s[matches[:, 0]])
    error = np.linalg.norm(projected - kp_t[matches[:, 1]], axis=1)
    with np.errstate(invalid="ignore"):
        return error <= threshold


def matching_score(correct: np.ndarray, n_s: int, n_t: int) -> float:
    """Correct matches per detection in the shared view, averaged over the two images.

    Args:
        correct: (M,) bool, from :func:`correct_matches`.
        n_s: number of source keypoints in the shared view (``shared_view(...)[0].sum()``).
        n_t: number of target keypoints in the shared view (``shared_view(...)[1].sum()``).

    Returns:
        ``(c / max(n_s, 1) + c / max(n_t, 1)) / 2`` with c the number of correct matches (an
        image with no detection in the shared view contributes 0, as in SuperPoint); nan if
        neither image has one.
    """
    if n_s + n_t == 0:
        return float("nan")
    c = float(np.count_nonzero(correct))
    return 0.5 * (c / max(n_s, 1) + c / max(n_t, 1))


def mean_matching_accuracy(correct: np.ndarray) -> float:
    """Correct / reported matches: (M,) bool -> float, nan if there is no match."""
    correct = np.asarray(correct, bool).reshape(-1)
    return float(correct.mean()) if len(correct) else float("nan")


def correspondences(
    kp_s: np.ndarray, kp_t: np.ndarray, H: np.ndarray, threshold: float = 3.0
) -> int:
    """Ground-truth correspondences of the direction s -> t: source keypoints with a target
    detection within ``threshold`` of ``H q_s``.

    MultiPoint's recall denominator of mAP (``n_gt_optical`` in ``compute_descriptor_metrics``
    of ethz-asl/multipoint, ``multipoint/utils/evaluation.py``). Call it with the images'
    roles swapped and ``H^-1`` for the direction t -> s.

    Args:
        kp_s: (N, 2) source keypoints (x, y).
        kp_t: (K, 2) target keypoints (x, y).
        H: (3, 3) ground truth source -> target.
        threshold: largest distance in target pixels, the threshold of :func:`correct_matches`
            (so a correct match's source keypoint is always a correspondence).

    Returns:
        The number of such source keypoints (any detection counts, in the common view or not;
        a point ``H`` maps to infinity never does).
    """
    kp_s, kp_t = _points(kp_s, "kp_s"), _points(kp_t, "kp_t")
    warped = transform_points_np(np.asarray(H, np.float64), kp_s)
    with np.errstate(invalid="ignore"):
        return int(np.count_nonzero(_nearest_distance(warped, kp_t) <= threshold))
