"""The test protocol: every method on the classical and the weighted pipelines, per-pair rows.

Each test pair gets one seeded ground-truth homography (the same for every method), applied to
one image of the pair at full size (512x640 for the MultiPoint data), without photometric
augmentation. A method's features are computed once per image and every pipeline of the method
runs on them. A pair that fails in any way becomes a failure row with its reason; it never stops
the evaluation and is never dropped.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import ThreadpoolController
from tqdm import tqdm

from xspec.data.hdf5 import iter_pairs
from xspec.data.homography import sample_homography, warp_image
from xspec.data.split import Subset
from xspec.evaluation.feature_metrics import (
    correct_matches,
    matching_score,
    mean_average_precision,
    mean_matching_accuracy,
    repeatability,
    shared_view,
    success_rates,
)
from xspec.evaluation.metrics import mean_corner_error
from xspec.methods import FeatureMethod, Features
from xspec.params import EvaluateParams
from xspec.registration.classical import classical_register
from xspec.registration.pipelines import WeightedPipeline

REGISTRATION_COLUMNS = [
    "method", "pipeline", "pair", "flight", "ace", "n_matches", "n_inliers", "failed", "reason",
    "seconds_features", "seconds_registration",
    *(f"h_gt_{i}" for i in range(9)), *(f"h_est_{i}" for i in range(9)),
]  # fmt: skip
FEATURE_COLUMNS = [
    "method", "pair", "flight", "n_keypoints", "repeatability", "matching_score", "mma",
]  # fmt: skip
MATCH_COLUMNS = ["method", "pair", "distance", "correct"]


@dataclass(frozen=True)
class ProtocolPair:
    """One test pair: the source image, the target image warped by H, and H (source -> target).

    Attributes:
        source, target: (H, W) float32 in [0, 1].
        homography: (3, 3) float64.
    """

    key: str
    flight: str
    source: np.ndarray
    target: np.ndarray
    homography: np.ndarray


def protocol_pairs(subset: Subset, params: EvaluateParams) -> Iterator[ProtocolPair]:
    """The test pairs in key order, each warped by its own seeded homography."""
    keys = subset.keys[: params.max_pairs] if params.max_pairs else subset.keys
    for index, pair in enumerate(iter_pairs(subset.images, keys)):
        h, w = pair.optical.shape
        rng = np.random.default_rng(np.random.SeedSequence([params.seed, index]))
        homography = sample_homography(rng, h, w, params.homography)
        if params.source_spectrum == "thermal":
            source, other = pair.thermal, pair.optical
        else:
            source, other = pair.optical, pair.thermal
        target, _ = warp_image(other, homography, (h, w))
        flight = str(pair.attrs.get("flight", ""))
        yield ProtocolPair(pair.key, flight, source, target.astype(np.float32), homography)


@dataclass
class Rows:
    """Per-pair results of one method: registration, feature and match rows."""

    registration: list[dict] = field(default_factory=list)
    features: list[dict] = field(default_factory=list)
    matches: list[dict] = field(default_factory=list)


def _registration_row(
    method: str,
    pipeline: str,
    pair: ProtocolPair,
    estimate: np.ndarray | None,
    n_matches: int,
    n_inliers: int,
    reason: str,
    seconds_features: float,
    seconds_registration: float,
) -> dict:
    size = pair.source.shape
    if estimate is None:
        ace = math.inf
    else:
        ace = float(
            mean_corner_error(
                torch.from_numpy(estimate)[None], torch.from_numpy(pair.homography)[None], size
            )[0]
        )
    failed = not math.isfinite(ace)
    est = np.full(9, np.nan) if estimate is None else estimate.reshape(9)
    return {
        "method": method, "pipeline": pipeline, "pair": pair.key, "flight": pair.flight,
        "ace": ace, "n_matches": n_matches, "n_inliers": n_inliers, "failed": failed,
        "reason": reason or ("non-finite estimate" if failed else ""),
        "seconds_features": seconds_features, "seconds_registration": seconds_registration,
        **{f"h_gt_{i}": float(v) for i, v in enumerate(pair.homography.reshape(9))},
        **{f"h_est_{i}": float(v) for i, v in enumerate(est)},
    }  # fmt: skip


def _classical(
    method: str, pair: ProtocolPair, fs: Features, ft: Features, params: EvaluateParams, rows: Rows
) -> tuple[np.ndarray | None, int, int, str]:
    r = params.classical
    result = classical_register(
        fs.keypoints, fs.descriptors, ft.keypoints, ft.descriptors, fs.binary,
        r.threshold, r.confidence, r.max_iters, r.seed,
    )  # fmt: skip
    thresholds = params.thresholds
    correct = correct_matches(
        fs.keypoints, ft.keypoints, result.matches, pair.homography, thresholds.correct_px
    )
    inside_s, inside_t = shared_view(fs.keypoints, ft.keypoints, pair.homography, pair.source.shape)
    rows.features.append(
        {
            "method": method, "pair": pair.key, "flight": pair.flight,
            "n_keypoints": (len(fs) + len(ft)) / 2,
            "repeatability": repeatability(
                fs.keypoints, ft.keypoints, pair.homography, pair.source.shape,
                thresholds.repeatability_px,
            ),
            "matching_score": matching_score(correct, int(inside_s.sum()), int(inside_t.sum())),
            "mma": mean_matching_accuracy(correct),
        }
    )  # fmt: skip
    rows.matches.extend(
        {"method": method, "pair": pair.key, "distance": float(d), "correct": bool(c)}
        for d, c in zip(result.distances, correct, strict=True)
    )
    return result.homography, result.n_matches, result.n_inliers, result.reason


def _weighted(
    pair: ProtocolPair, fs: Features, ft: Features, pipeline: WeightedPipeline
) -> tuple[np.ndarray | None, int, int, str]:
    if fs.dense is None or ft.dense is None:
        raise ValueError("the weighted pipeline needs a learned method's dense maps")
    est = pipeline(fs.dense, ft.dense, pair.source.shape)
    n_inliers = int(est.inliers[0].sum())
    if not bool(est.ok[0]):
        return None, est.src_points.shape[1], n_inliers, "weighted RANSAC or DLT failed"
    return est.homography[0].double().numpy(), est.src_points.shape[1], n_inliers, ""


def weighted_pipeline(params: EvaluateParams) -> WeightedPipeline:
    """The weighted pipeline with the evaluation's settings (``evaluate.weighted``)."""
    w = params.weighted
    return WeightedPipeline(
        w.temperature, w.ransac.threshold, w.ransac.confidence, w.ransac.max_iters, w.window,
        w.ransac.seed,
    )  # fmt: skip


def evaluate_method(
    name: str,
    method: FeatureMethod,
    pipelines: Sequence[str],
    pairs: Iterator[ProtocolPair],
    params: EvaluateParams,
    total: int | None = None,
) -> Rows:
    """Run one method and each of its pipelines over the test pairs."""
    with _openblas_on_one_thread():
        return _evaluate_pairs(name, method, pipelines, pairs, params, total)


def _openblas_on_one_thread() -> contextlib.AbstractContextManager:
    """Limit numpy's and OpenCV's OpenBLAS to one thread (torch's own pools are untouched).

    OpenBLAS threads busy-wait after a call. On a small machine they hold the cores that torch's
    OpenMP threads need next: after the mask of :func:`warp_image` in :func:`protocol_pairs` (one
    matrix product over every pixel), the next 512x640 network call took 133 ms instead of 79 ms
    on 2 cores. The products split over rows, so the numbers do not change.
    """
    return ThreadpoolController().select(internal_api="openblas").limit(limits=1)


def _evaluate_pairs(
    name: str,
    method: FeatureMethod,
    pipelines: Sequence[str],
    pairs: Iterator[ProtocolPair],
    params: EvaluateParams,
    total: int | None,
) -> Rows:
    rows = Rows()
    weighted = weighted_pipeline(params)
    for pair in tqdm(pairs, total=total, desc=f"evaluate {name}", unit="pair"):
        try:
            start = time.perf_counter()
            fs, ft = method(pair.source), method(pair.target)
            seconds_features = time.perf_counter() - start
        except Exception as err:  # a failing pair is a row, never a stop
            for pipeline in pipelines:
                rows.registration.append(
                    _registration_row(
                        name, pipeline, pair, None, 0, 0, f"features failed: {err!r}", 0.0, 0.0
                    )
                )
            continue
        for pipeline in pipelines:
            start = time.perf_counter()
            try:
                if pipeline == "classical":
                    result = _classical(name, pair, fs, ft, params, rows)
                else:
                    result = _weighted(pair, fs, ft, weighted)
            except Exception as err:
                traceback.print_exc()
                result = (None, 0, 0, f"{pipeline} pipeline failed: {err!r}")
            rows.registration.append(
                _registration_row(
                    name, pipeline, pair, *result, seconds_features,
                    time.perf_counter() - start,
                )
            )  # fmt: skip
    return rows


def summarise(rows: Rows, params: EvaluateParams) -> dict:
    """The headline numbers: success@eps per pipeline, and the classical feature metrics."""
    summary: dict = {}
    pipelines = sorted({r["pipeline"] for r in rows.registration})
    for pipeline in pipelines:
        ace = np.array([r["ace"] for r in rows.registration if r["pipeline"] == pipeline])
        rates = success_rates(ace, tuple(params.thresholds.success_px))
        summary[pipeline] = {
            "pairs": int(len(ace)),
            **{f"success@{eps:g}": rate for eps, rate in rates.items()},
            "ace_median": float(np.median(ace)) if len(ace) else math.nan,
        }
    if rows.features:

        def mean(key: str) -> float:
            values = np.array([r[key] for r in rows.features], dtype=float)
            return float(np.nanmean(values)) if np.isfinite(values).any() else math.nan

        summary["features"] = {
            "n_keypoints": mean("n_keypoints"),
            "repeatability": mean("repeatability"),
            "matching_score": mean("matching_score"),
            "mma": mean("mma"),
            "map": mean_average_precision(
                np.array([m["distance"] for m in rows.matches]),
                np.array([m["correct"] for m in rows.matches], dtype=bool),
            ),
        }
    return summary


def _write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def write_rows(rows: Rows, summary: dict, out_dir: Path, summary_path: Path) -> None:
    """``registration.csv``, ``features.csv``, ``matches.csv`` and the summary JSON."""
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(out_dir / "registration.csv", REGISTRATION_COLUMNS, rows.registration)
    _write_csv(out_dir / "features.csv", FEATURE_COLUMNS, rows.features)
    _write_csv(out_dir / "matches.csv", MATCH_COLUMNS, rows.matches)
    summary_path.parent.mkdir(parents=True, exist_ok=True)
    summary_path.write_text(json.dumps(summary, indent=1, default=float) + "\n")
