"""Per-pair feature metrics of the classical pipeline, by MultiPoint's definitions.

Per pair: repeatability, matching score, mean matching accuracy (MMA), the correctness of
each match and the number of ground-truth correspondences (mAP's recall denominator).
Aggregates over pairs (means, mAP of the matches ranked by descriptor distance, success rates of
the ACE) are defined once, in SQL (``reports/sql/views.sql``). Every distance threshold is an
argument. The definitions follow ethz-asl/multipoint's ``multipoint/utils/evaluation.py``
(``compute_repeatability_multispectral``, ``compute_descriptor_metrics``).

Definitions (source image s, target image t of the same size, ground truth H mapping s -> t;
the target is the warped image):

- **Border detections are masked** (:func:`valid_targets`): a target detection counts only if
  ``H^-1 q_t`` lies inside the source image, i.e. outside the mirrored border the warp filled in
  (MultiPoint multiplies the warped image's detection map by the warp's valid mask). Masked
  detections are removed from the target before every metric below, and so are the matches
  they are in (:func:`drop_border_targets`). One difference remains: MultiPoint masks before
  non-maximum suppression and matching, this is done after (the registration pipeline never sees
  the ground truth), so a masked detection's mutual nearest neighbour is not re-matched.
- **Common view of the source.** A source keypoint counts if ``H q_s`` lies inside the target
  image (:func:`points_inside`: rounds to a pixel of the image).
- **Repeatability** (``compute_repeatability_multispectral``): a counted source keypoint is
  repeated if some target detection lies within ``threshold`` of ``H q_s``, measured in the
  target image; a (kept) target keypoint is repeated if some source detection lies within
  ``threshold`` of ``H^-1 q_t``, measured in the source image. Repeatability =
  (repeated_s + repeated_t) / (counted_s + counted_t); nan if nothing is counted (MultiPoint
  skips such a pair). MultiPoint truncates the warped points to integer pixels; here they stay
  real-valued.
- **Correct match**: ``||H q_s - q_t|| <= threshold`` in target pixels for the direction
  s -> t, ``||H^-1 q_t - q_s|| <= threshold`` in source pixels for t -> s
  (:func:`correct_matches` with the images' roles swapped). A mutual nearest neighbour is the
  same match, with the same descriptor distance, in both directions; only the frame its error is
  measured in differs.
- **Matching score** (MultiPoint's m-score): ``(correct_st / counted_s + correct_ts /
  counted_t) / 2``, each direction's correct matches per detection of its query image in the
  other's view; a direction with no such detection scores 0 (as MultiPoint).
- **MMA**: correct (s -> t) / reported matches (MultiPoint reports none).
- **Ground-truth correspondences** (MultiPoint's ``n_gt_optical`` / ``n_gt_thermal``): for the
  direction s -> t, the source keypoints with some target detection within ``threshold`` of
  ``H q_s`` (target pixels); for t -> s, the target keypoints with some source detection within
  ``threshold`` of ``H^-1 q_t`` (source pixels). Every (kept) detection counts, with no
  common-view filter (as MultiPoint): :func:`correspondences`.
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


def valid_targets(kp_t: np.ndarray, H: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Which target detections lie outside the warped image's mirrored border.

    Args:
        kp_t: (K, 2) target keypoints (x, y).
        H: (3, 3) ground truth source -> target.
        image_size: (H, W) of the source image.

    Returns:
        (K,) bool: ``H^-1 q_t`` inside the source (MultiPoint's valid mask at the detection).
    """
    kp_t = _points(kp_t, "kp_t")
    return points_inside(transform_points_np(np.linalg.inv(np.asarray(H, np.float64)), kp_t),
                         image_size)  # fmt: skip


def drop_border_targets(
    kp_t: np.ndarray, matches: np.ndarray, distances: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The target detections ``valid`` keeps, and the matches between kept detections.

    Args:
        kp_t: (K, 2) target keypoints.
        matches: (M, 2) int (source index, target index).
        distances: (M,) descriptor distances of the matches.
        valid: (K,) bool, from :func:`valid_targets`.

    Returns:
        (K', 2) kept keypoints, (M', 2) matches re-indexed into them, (M',) their distances.
    """
    kp_t = _points(kp_t, "kp_t")
    valid = np.asarray(valid, bool).reshape(-1)
    matches = np.asarray(matches, np.int64).reshape(-1, 2)
    distances = np.asarray(distances).reshape(-1)
    new_index = np.cumsum(valid) - 1
    keep = valid[matches[:, 1]] if len(matches) else np.zeros(0, bool)
    kept = matches[keep]
    return kp_t[valid], np.stack([kept[:, 0], new_index[kept[:, 1]]], 1), distances[keep]


def repeatability(
    kp_s: np.ndarray,
    kp_t: np.ndarray,
    H: np.ndarray,
    image_size: tuple[int, int],
    threshold: float = 3.0,
) -> float:
    """Share of detections in the common view with a counterpart within ``threshold`` px.

    Args:
        kp_s: (N, 2) source keypoints (x, y).
        kp_t: (K, 2) target keypoints (x, y), border detections already masked.
        H: (3, 3) ground truth source -> target.
        image_size: (H, W) of both images.
        threshold: largest distance to a counterpart, in the counterpart's image.

    Returns:
        (repeated_s + repeated_t) / (counted_s + counted_t), nan if no keypoint is counted. A
        counterpart may be any detection of the other image, counted or not (as MultiPoint).
    """
    kp_s, kp_t = _points(kp_s, "kp_s"), _points(kp_t, "kp_t")
    H = np.asarray(H, np.float64)
    inside_s, inside_t = shared_view(kp_s, kp_t, H, image_size)
    n = int(inside_s.sum() + inside_t.sum())
    if n == 0:
        return float("nan")
    warped_s = transform_points_np(H, kp_s[inside_s])
    warped_t = transform_points_np(np.linalg.inv(H), kp_t[inside_t])
    repeated_s = _nearest_distance(warped_s, kp_t) <= threshold  # target pixels
    repeated_t = _nearest_distance(warped_t, kp_s) <= threshold  # source pixels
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


def matching_score(correct: np.ndarray, correct_source: np.ndarray, n_s: int, n_t: int) -> float:
    """MultiPoint's m-score: each direction's correct matches per counted detection, averaged.

    Args:
        correct: (M,) bool, the matches correct in target pixels (direction s -> t).
        correct_source: (M,) bool, the same matches correct in source pixels (t -> s).
        n_s: source keypoints whose warp lies inside the target (``shared_view(...)[0]``).
        n_t: target keypoints whose warp lies inside the source (``shared_view(...)[1]``).

    Returns:
        ``(c_st / n_s + c_ts / n_t) / 2``; a direction with ``n = 0`` scores 0 (as MultiPoint).
    """
    c_st = float(np.count_nonzero(correct))
    c_ts = float(np.count_nonzero(correct_source))
    return 0.5 * ((c_st / n_s if n_s else 0.0) + (c_ts / n_t if n_t else 0.0))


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
