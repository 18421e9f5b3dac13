"""Scoring: per-pair metrics from the exported predictions (``evaluate.thresholds``).

Reads what :mod:`xspec.evaluation.predict` wrote and writes the per-pair rows that are the only
stored truth of the evaluation; every aggregate over them (success rates, mean feature metrics,
mAP) is defined once, in SQL (``reports/sql/``).

- ``registration``: one row per pair and pipeline: ACE (+inf for a failure), matches, inliers,
  reason, seconds, the ground-truth and estimated homographies.
- ``features``: one row per pair of a method with discrete matches (the classical pipeline),
  by MultiPoint's definitions (:mod:`xspec.evaluation.feature_metrics`: the target's detections
  in the warp's mirrored border masked, each direction judged in its own frame): N_K (all
  detections), repeatability, matching score, MMA, and the ground-truth correspondences of each
  direction (``n_gt_source``: source keypoints with a target detection within
  ``thresholds.correct_px`` of ``H q_s``; ``n_gt_target``: target keypoints with a source
  detection within it of ``H^-1 q_t``), mAP's recall denominators.
- ``matches``: one row per discrete match between kept detections: descriptor distance and
  correctness in each direction: ``correct`` (source -> target, ``||H q_s - q_t|| <=
  correct_px`` in target pixels) and ``correct_source`` (target -> source, ``||H^-1 q_t - q_s||
  <= correct_px`` in source pixels).

mAP is MultiPoint's (``compute_descriptor_metrics`` in ethz-asl/multipoint,
``multipoint/utils/evaluation.py``), which matches each pair twice, optical -> thermal and
thermal -> optical, with OpenCV's cross-checked brute-force matcher. Cross-checked matches are
the mutual nearest neighbours, so both directions hold the same matches with the same distances
(the (source, target) pairs the predictions store); what differs per direction is the frame a
match's error is measured in (``correct`` / ``correct_source``) and the recall denominator
(``n_gt_source`` / ``n_gt_target``). ``reports/sql/views.sql`` ranks and averages them.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from xspec.atomic import atomic_path, write_text
from xspec.evaluation.feature_metrics import (
    correct_matches,
    correspondences,
    drop_border_targets,
    matching_score,
    mean_matching_accuracy,
    repeatability,
    shared_view,
    valid_targets,
)
from xspec.evaluation.predict import PairPrediction, read_header, read_predictions
from xspec.geometry import mean_corner_error
from xspec.params import EvalThresholds

REGISTRATION_COLUMNS = [
    "method", "pipeline", "pair", "flight", "ace", "n_matches", "n_inliers", "failed", "reason",
    "seconds_features", "seconds_registration",
    *(f"h_gt_{i}" for i in range(9)), *(f"h_est_{i}" for i in range(9)),
]  # fmt: skip
FEATURE_COLUMNS = [
    "method", "pair", "flight", "n_keypoints", "repeatability", "matching_score", "mma",
    "n_gt_source", "n_gt_target",
]  # fmt: skip
MATCH_COLUMNS = ["method", "pair", "distance", "correct", "correct_source"]
STATUS = "method.json"


@dataclass
class Rows:
    """Per-pair results of one method: registration, feature and match rows."""

    registration: list[dict] = field(default_factory=list)
    features: list[dict] = field(default_factory=list)
    matches: list[dict] = field(default_factory=list)


def pair_ace(estimate: np.ndarray | None, truth: np.ndarray, size: tuple[int, int]) -> float:
    """ACE of a (3, 3) estimate against the (3, 3) truth in pixels; +inf for a failure."""
    if estimate is None:
        return math.inf
    ace = mean_corner_error(torch.from_numpy(estimate)[None], torch.from_numpy(truth)[None], size)
    return float(ace[0])


def score_pair(method: str, p: PairPrediction, thresholds: EvalThresholds, rows: Rows) -> None:
    """Append the rows of one predicted pair to ``rows``."""
    for pipeline, est in p.estimates.items():
        ace = pair_ace(est.homography, p.homography_gt, p.size)
        failed = not math.isfinite(ace)
        h_est = np.full(9, np.nan) if est.homography is None else est.homography.reshape(9)
        rows.registration.append(
            {
                "method": method, "pipeline": pipeline, "pair": p.key, "flight": p.flight,
                "ace": ace, "n_matches": est.n_matches, "n_inliers": est.n_inliers,
                "failed": failed,
                "reason": est.reason or ("non-finite estimate" if failed else ""),
                "seconds_features": p.seconds_features,
                "seconds_registration": p.seconds[pipeline],
                **{f"h_gt_{i}": float(v) for i, v in enumerate(p.homography_gt.reshape(9))},
                **{f"h_est_{i}": float(v) for i, v in enumerate(h_est)},
            }
        )  # fmt: skip
        if est.matches is not None and pipeline not in p.raised and p.source is not None:
            _score_features(method, p, est.matches, est.distances, thresholds, rows)


def _score_features(
    method: str,
    p: PairPrediction,
    matches: np.ndarray,
    distances: np.ndarray,
    thresholds: EvalThresholds,
    rows: Rows,
) -> None:
    kp_s, h = p.source.keypoints, p.homography_gt
    h_inv = np.linalg.inv(h)
    px = thresholds.correct_px
    kp_t, matches, distances = drop_border_targets(
        p.target.keypoints, matches, distances, valid_targets(p.target.keypoints, h, p.size)
    )
    correct = correct_matches(kp_s, kp_t, matches, h, px)  # source -> target, target pixels
    correct_source = correct_matches(kp_t, kp_s, matches[:, ::-1], h_inv, px)  # source pixels
    inside_s, inside_t = shared_view(kp_s, kp_t, h, p.size)
    n_s, n_t = int(inside_s.sum()), int(inside_t.sum())
    rows.features.append(
        {
            "method": method, "pair": p.key, "flight": p.flight,
            "n_keypoints": (len(kp_s) + len(p.target.keypoints)) / 2,
            "repeatability": repeatability(kp_s, kp_t, h, p.size, thresholds.repeatability_px),
            "matching_score": matching_score(correct, correct_source, n_s, n_t),
            "mma": mean_matching_accuracy(correct),
            "n_gt_source": correspondences(kp_s, kp_t, h, px),
            "n_gt_target": correspondences(kp_t, kp_s, h_inv, px),
        }
    )  # fmt: skip
    rows.matches.extend(
        {
            "method": method, "pair": p.key, "distance": float(d), "correct": bool(c),
            "correct_source": bool(cs),
        }
        for d, c, cs in zip(distances, correct, correct_source, strict=True)
    )  # fmt: skip


def score(method: str, predictions: Iterable[PairPrediction], thresholds: EvalThresholds) -> Rows:
    """The rows of every predicted pair of one method."""
    rows = Rows()
    for p in predictions:
        score_pair(method, p, thresholds, rows)
    return rows


def _write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def write_rows(rows: Rows, out_dir: str | Path, not_run: str = "") -> None:
    """``registration.csv``, ``features.csv``, ``matches.csv`` and ``method.json`` (whether the
    method ran) in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(out_dir / "registration.csv", REGISTRATION_COLUMNS, rows.registration)
    _write_csv(out_dir / "features.csv", FEATURE_COLUMNS, rows.features)
    _write_csv(out_dir / "matches.csv", MATCH_COLUMNS, rows.matches)
    write_text(out_dir / STATUS, json.dumps({"not_run": not_run or None}) + "\n")


def score_file(predictions: str | Path, thresholds: EvalThresholds, out_dir: str | Path) -> Rows:
    """Score one method's predictions file and write its rows to ``out_dir``."""
    header = read_header(predictions)
    rows = score(header.method, read_predictions(predictions), thresholds)
    write_rows(rows, out_dir, header.not_run)
    return rows
