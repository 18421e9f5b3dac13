"""Predictions: each method once over the test protocol, exported before any metric.

A method's features are computed once per image and every pipeline of the method registers the
pair from them (:func:`register_pair`, the one registration path, which ``xspec register``
uses too). What they predict is written to one HDF5 file per method (:func:`write_predictions`),
the way glue-factory exports predictions before it evaluates them; scoring
(:mod:`xspec.evaluation.score`) and the report's figures read it and never re-run a network.

File layout (``predictions.h5``)::

    /                      attrs: method, kind, pipelines (JSON list), not_run ("" if it ran)
    /<pair>/               attrs: flight, height, width, seconds_features, error ("" or why the
                           features failed)
        homography_gt      (3, 3) float64, source -> target
        source/, target/   keypoints (N, 2) float32 (x, y), scores (N,) float32
        <pipeline>/        attrs: reason ("" if ok), raised (bool: the pipeline raised, so
                           no feature metrics), seconds
            homography     (3, 3) float64, NaN when failed
            src_points, dst_points (M, 2) float32;  inliers (M,) bool
            matches (M, 2) int64, distances (M,) float64   (discrete matching only)
            weights (M,) float32                            (weighted estimates only)

A pair that fails in any way is recorded with its reason; it never stops the run and is never
dropped.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import h5py
import numpy as np
from threadpoolctl import ThreadpoolController
from tqdm import tqdm

from xspec.evaluation.protocol import ProtocolPair
from xspec.methods.base import FeatureMethod, Features
from xspec.registration.interface import Estimate, RegistrationPipeline

FILE = "predictions.h5"
T = TypeVar("T")
FeaturePair = tuple[Features, Features]


@dataclass
class PairPrediction:
    """What one method predicted on one test pair.

    Attributes:
        key, flight, size, homography_gt: the protocol pair ((H, W), (3, 3) float64).
        source, target: the two images' features; None when they failed (``error``).
        estimates: pipeline -> :class:`Estimate`.
        raised: pipelines that raised (their estimate is a failure with the error as reason).
        seconds_features: both images' features; seconds: pipeline -> registration time.
    """

    key: str
    flight: str
    size: tuple[int, int]
    homography_gt: np.ndarray
    source: Features | None
    target: Features | None
    estimates: dict[str, Estimate]
    error: str = ""
    raised: set[str] = field(default_factory=set)
    seconds_features: float = 0.0
    seconds: dict[str, float] = field(default_factory=dict)


def failed_estimate(reason: str) -> Estimate:
    """A failure without matches."""
    none = np.zeros((0, 2), np.float32)
    return Estimate(None, reason, none, none, np.zeros(0, bool))


def _timed(fn: Callable[..., T], *args: Any) -> tuple[T, float]:
    start = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - start


def _features(method: FeatureMethod, source: np.ndarray, target: np.ndarray) -> FeaturePair:
    return method(source), method(target)


def register_pair(
    method: FeatureMethod,
    pipelines: Mapping[str, RegistrationPipeline],
    source: np.ndarray,
    target: np.ndarray,
) -> tuple[Features, Features, dict[str, Estimate]]:
    """Features of both images once, then every pipeline on them.

    Args:
        source, target: (H, W) float32 images in [0, 1].

    Returns:
        source and target features, pipeline -> estimate. Exceptions propagate
        (:func:`predict_pair` turns them into recorded failures).
    """
    fs, ft = _features(method, source, target)
    return fs, ft, {name: pipeline(fs, ft, source.shape) for name, pipeline in pipelines.items()}


def predict_pair(
    method: FeatureMethod, pipelines: Mapping[str, RegistrationPipeline], pair: ProtocolPair
) -> PairPrediction:
    """:func:`register_pair` on a protocol pair, timed; any failure becomes a recorded one."""
    out = PairPrediction(pair.key, pair.flight, pair.size, pair.homography, None, None, {})
    try:
        (out.source, out.target), out.seconds_features = _timed(
            _features, method, pair.source, pair.target
        )
    except Exception as err:  # a failing pair is a record, never a stop
        out.error = f"features failed: {err!r}"
        out.estimates = {name: failed_estimate(out.error) for name in pipelines}
        out.seconds = dict.fromkeys(pipelines, 0.0)
        return out
    for name, pipeline in pipelines.items():
        start = time.perf_counter()
        try:
            out.estimates[name] = pipeline(out.source, out.target, pair.size)
        except Exception as err:
            traceback.print_exc()
            out.estimates[name] = failed_estimate(f"{name} pipeline failed: {err!r}")
            out.raised.add(name)
        out.seconds[name] = time.perf_counter() - start
    return out


def predict(
    name: str,
    method: FeatureMethod,
    pipelines: Mapping[str, RegistrationPipeline],
    pairs: Iterable[ProtocolPair],
    total: int | None = None,
) -> Iterator[PairPrediction]:
    """:func:`predict_pair` over the test pairs, with a progress bar."""
    with _openblas_on_one_thread():
        for pair in tqdm(pairs, total=total, desc=f"predict {name}", unit="pair"):
            yield predict_pair(method, pipelines, pair)


def _openblas_on_one_thread() -> contextlib.AbstractContextManager:
    """Limit numpy's and OpenCV's OpenBLAS to one thread (torch's own pools are untouched).

    OpenBLAS threads busy-wait after a call. On a small machine they hold the cores that torch's
    OpenMP threads need next, e.g. after the valid mask of ``warp_image`` (one matrix product
    over every pixel), and slow the next network call. The products split over rows, so the
    numbers do not change.
    """
    return ThreadpoolController().select(internal_api="openblas").limit(limits=1)


def _write_features(group: h5py.Group, features: Features) -> None:
    group.create_dataset("keypoints", data=np.asarray(features.keypoints, np.float32))
    group.create_dataset("scores", data=np.asarray(features.scores, np.float32))


def _write_estimate(group: h5py.Group, est: Estimate, raised: bool, seconds: float) -> None:
    group.attrs.update(reason=est.reason, raised=raised, seconds=seconds)
    h = np.full((3, 3), np.nan) if est.homography is None else est.homography
    group.create_dataset("homography", data=np.asarray(h, np.float64))
    group.create_dataset("src_points", data=np.asarray(est.src_points, np.float32).reshape(-1, 2))
    group.create_dataset("dst_points", data=np.asarray(est.dst_points, np.float32).reshape(-1, 2))
    group.create_dataset("inliers", data=np.asarray(est.inliers, bool).reshape(-1))
    if est.matches is not None:
        group.create_dataset("matches", data=np.asarray(est.matches, np.int64).reshape(-1, 2))
        group.create_dataset("distances", data=np.asarray(est.distances, np.float64))
    if est.weights is not None:
        group.create_dataset("weights", data=np.asarray(est.weights, np.float32))


def write_predictions(
    path: str | Path,
    method: str,
    kind: str,
    pipelines: Iterable[str],
    predictions: Iterable[PairPrediction],
    not_run: str = "",
) -> int:
    """Write the predictions of one method (layout in the module docstring), atomically.

    Returns:
        the number of pairs written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    count = 0
    try:
        with h5py.File(tmp, "w", track_order=True) as f:  # pairs in protocol order
            f.attrs.update(
                method=method, kind=kind, pipelines=json.dumps(list(pipelines)), not_run=not_run
            )
            for p in predictions:
                g = f.create_group(p.key)
                g.attrs.update(
                    flight=p.flight, height=p.size[0], width=p.size[1],
                    seconds_features=p.seconds_features, error=p.error,
                )  # fmt: skip
                g.create_dataset("homography_gt", data=np.asarray(p.homography_gt, np.float64))
                if p.source is not None and p.target is not None:
                    _write_features(g.create_group("source"), p.source)
                    _write_features(g.create_group("target"), p.target)
                for name, est in p.estimates.items():
                    _write_estimate(
                        g.create_group(name), est, name in p.raised, p.seconds.get(name, 0.0)
                    )
                count += 1
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return count


@dataclass(frozen=True)
class PredictionsFile:
    """The header of a predictions file: the method, its kind and pipelines, and why it was
    not run ("" if it ran)."""

    path: Path
    method: str
    kind: str
    pipelines: list[str]
    not_run: str


def _read_features(group: h5py.Group) -> Features:
    keypoints = group["keypoints"][()]
    return Features(keypoints, group["scores"][()], np.zeros((len(keypoints), 0), np.float32))


def _read_estimate(group: h5py.Group) -> Estimate:
    h = group["homography"][()]
    optional = {k: group[k][()] for k in ("matches", "distances", "weights") if k in group}
    return Estimate(
        homography=None if np.isnan(h).any() else h,
        reason=str(group.attrs["reason"]),
        src_points=group["src_points"][()],
        dst_points=group["dst_points"][()],
        inliers=group["inliers"][()],
        **optional,
    )


def _read_pair(g: h5py.Group, pipelines: list[str]) -> PairPrediction:
    has_features = "source" in g and "target" in g
    return PairPrediction(
        key=g.name.lstrip("/"),
        flight=str(g.attrs["flight"]),
        size=(int(g.attrs["height"]), int(g.attrs["width"])),
        homography_gt=g["homography_gt"][()],
        source=_read_features(g["source"]) if has_features else None,
        target=_read_features(g["target"]) if has_features else None,
        estimates={name: _read_estimate(g[name]) for name in pipelines},
        error=str(g.attrs["error"]),
        raised={name for name in pipelines if bool(g[name].attrs["raised"])},
        seconds_features=float(g.attrs["seconds_features"]),
        seconds={name: float(g[name].attrs["seconds"]) for name in pipelines},
    )


def read_header(path: str | Path) -> PredictionsFile:
    """The header of a predictions file; ResultsError naming the file if it is unusable."""
    from xspec.evaluation.results import ResultsError

    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: predictions not found (run its predict stage)")
    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            return PredictionsFile(
                path, str(a["method"]), str(a["kind"]), json.loads(a["pipelines"]),
                str(a["not_run"]),
            )  # fmt: skip
    except (OSError, KeyError, ValueError) as err:
        raise ResultsError(f"{path}: not a predictions file: {err}") from err


def read_predictions(
    path: str | Path, keys: Iterable[str] | None = None
) -> Iterator[PairPrediction]:
    """The pairs of a predictions file (``keys``, or all in protocol order), features without
    descriptors."""
    header = read_header(path)
    with h5py.File(header.path, "r") as f:
        for key in f if keys is None else keys:
            yield _read_pair(f[key], header.pipelines)
