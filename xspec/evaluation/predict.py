"""Predictions: each method once over the test protocol, exported before any metric.

A method's features are computed once per image and every pipeline of the method registers the
pair from them (:func:`register_pair`, the one registration path, which ``xspec register``
uses too). What they predict is written to one HDF5 file per method (:func:`write_predictions`),
the way glue-factory exports predictions before it evaluates them; scoring
(:mod:`xspec.evaluation.score`) and the report's figures read it and never re-run a network.

File layout (``predictions.h5``)::

    /                      attrs: method, kind, pipelines (JSON list), not_run ("" if it ran),
                           rotation_search (bool)
    /<pair>/               attrs: flight, height, width, seconds_features, error ("" or why the
                           features failed)
        homography_gt      (3, 3) float64, source -> target
        source/, target/   keypoints (N, 2) float32 (x, y), scores (N,) float32
        <pipeline>/        attrs: reason ("" if ok), raised (bool: the pipeline raised, so
                           no feature metrics), seconds, rotation (degrees, see below)
            homography     (3, 3) float64, NaN when failed
            src_points, dst_points (M, 2) float32;  inliers (M,) bool
            matches (M, 2) int64, distances (M,) float64   (discrete matching only)
            weights (M,) float32                            (weighted estimates only)

A pair that fails in any way is recorded with its reason; it never stops the run and is never
dropped.

Rotation search (``evaluate.methods.<name>.rotation_search``, ``xspec register
--rotation-search``): the source image is also rotated by 90°, 180° and 270°
(``np.rot90``), every pipeline registers each rotated source onto the target, and the estimate
with the most inliers (a successful one before a failure, the smaller angle on a tie) is kept,
composed back to the unrotated source: ``H = H_rot R``, with R the exact integer pixel map of
the rotation (:func:`rotation_homography`), so ACE is measured as without the search. Every
pipeline tries all four (the weighted pipeline takes source and target maps of different sizes).
The seconds include the search: ``seconds_features`` the
features of the four rotated sources and the target, a pipeline's ``seconds`` its four
registrations. The exported source features (``source/``) are those of the rotation the
pipelines with discrete matches chose, mapped back to the unrotated frame (``matches`` index
them); if such pipelines chose different rotations, those features one after the other (with
the match indices offset). Each pipeline group's attribute ``rotation`` is the chosen angle in
degrees (0 without the search), the root's ``rotation_search`` says whether it ran.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import h5py
import numpy as np
from threadpoolctl import ThreadpoolController
from tqdm import tqdm

from xspec.evaluation.protocol import ProtocolPair
from xspec.geometry import transform_points_np
from xspec.methods.base import FeatureMethod, Features
from xspec.registration.interface import Estimate, RegistrationPipeline

FILE = "predictions.h5"
T = TypeVar("T")
QUARTER_TURNS = (0, 1, 2, 3)  # the rotations of the search, in units of 90° (np.rot90's k)


@dataclass
class PairPrediction:
    """What one method predicted on one test pair.

    Attributes:
        key, flight, size, homography_gt: the protocol pair ((H, W), (3, 3) float64).
        source, target: the two images' features; None when they failed (``error``).
        estimates: pipeline -> :class:`Estimate`.
        raised: pipelines that raised (their estimate is a failure with the error as reason).
        seconds_features: both images' features; seconds: pipeline -> registration time
            (with rotation search: of every rotation tried).
        rotations: pipeline -> the source rotation its estimate comes from, in degrees (0
            without rotation search).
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
    rotations: dict[str, int] = field(default_factory=dict)


class PairRegistration(NamedTuple):
    """What :func:`register_pair` returns: both images' features (the source's in the
    unrotated frame), pipeline -> estimate (unrotated source -> target) and pipeline -> the
    chosen source rotation in degrees."""

    source: Features
    target: Features
    estimates: dict[str, Estimate]
    rotations: dict[str, int]


def failed_estimate(reason: str) -> Estimate:
    """A failure without matches."""
    none = np.zeros((0, 2), np.float32)
    return Estimate(None, reason, none, none, np.zeros(0, bool))


def _timed(fn: Callable[..., T], *args: Any) -> tuple[T, float]:
    start = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - start


def rotated_size(size: tuple[int, int], turns: int) -> tuple[int, int]:
    """(H, W) of an (H, W) image after ``turns`` quarter turns."""
    h, w = size
    return (h, w) if turns % 2 == 0 else (w, h)


def rotation_homography(turns: int, size: tuple[int, int]) -> np.ndarray:
    """(3, 3) float64 R mapping (x, y) pixels of an (H, W) image to the same pixels of
    ``np.rot90(image, turns)`` (counter-clockwise on screen), integer coordinates at pixel
    centres: one quarter turn is (x, y) -> (y, W - 1 - x). Its entries are integers, so it maps
    pixel positions exactly; its inverse is ``rotation_homography(-turns, rotated_size(size,
    turns))``."""
    h, w = size
    matrix = np.eye(3)
    for _ in range(turns % 4):
        matrix = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, w - 1.0], [0.0, 0.0, 1.0]]) @ matrix
        h, w = w, h
    return matrix


def _unrotate_points(points: np.ndarray, turns: int, size: tuple[int, int]) -> np.ndarray:
    """(N, 2) points of the source rotated by ``turns`` -> the same points of the (H, W)
    source, in their dtype (exact: the map has integer entries)."""
    if turns % 4 == 0:
        return points
    back = rotation_homography(-turns, rotated_size(size, turns))
    return transform_points_np(back, points).astype(np.asarray(points).dtype).reshape(-1, 2)


def _unrotate_estimate(
    est: Estimate, turns: int, size: tuple[int, int], offset: int = 0
) -> Estimate:
    """An estimate of the source rotated by ``turns`` (of size ``size`` unrotated) as one of
    the unrotated source: H R, source points mapped back, match indices offset by ``offset``
    (where the features of that rotation start among the exported ones)."""
    if turns % 4 == 0 and offset == 0:
        return est
    homography = est.homography
    if homography is not None:
        homography = homography @ rotation_homography(turns, size)
        homography = homography / homography[2, 2]
    matches = est.matches
    if matches is not None and offset:
        matches = matches + np.array([offset, 0], matches.dtype)
    return replace(
        est,
        homography=homography,
        src_points=_unrotate_points(est.src_points, turns, size),
        matches=matches,
    )


def _unrotate_features(features: Features, turns: int, size: tuple[int, int]) -> Features:
    """Features of the source rotated by ``turns`` with their keypoints in the unrotated frame
    (their dense maps, of the rotated image, are dropped)."""
    if turns % 4 == 0:
        return features
    points = _unrotate_points(features.keypoints, turns, size)
    return replace(features, keypoints=points, dense=None)


def _features(
    method: FeatureMethod, source: np.ndarray, target: np.ndarray, turns: Iterable[int]
) -> tuple[dict[int, Features], Features]:
    """Features of the source rotated by each of ``turns`` (turns -> Features, in the rotated
    frame) and of the target."""
    sources = {k: method(np.ascontiguousarray(np.rot90(source, k))) for k in turns}
    return sources, method(target)


def _search(
    name: str,
    pipeline: RegistrationPipeline,
    sources: Mapping[int, Features],
    target: Features,
    source_size: tuple[int, int],
    target_size: tuple[int, int],
) -> tuple[Estimate, int]:
    """Pipeline ``name`` on every rotated source it can take; the estimate with the most
    inliers (successes first, the first rotation on a tie) in the rotated frame, and its
    turns."""
    turns = list(sources)
    best: tuple[Estimate, int] | None = None
    for k in turns:
        est = pipeline(sources[k], target, rotated_size(source_size, k))
        if best is None or (est.ok, est.n_inliers) > (best[0].ok, best[0].n_inliers):
            best = (est, k)
    assert best is not None  # sources always holds turn 0
    return best


def _exported(
    sources: Mapping[int, Features],
    chosen: Mapping[str, tuple[Estimate, int]],
    size: tuple[int, int],
) -> tuple[Features, dict[str, Estimate]]:
    """The source features to export and every estimate, both in the unrotated source frame.

    The exported features are those of the rotations that the pipelines with discrete matches
    chose (one after the other if they differ, their match indices offset), or of the first
    pipeline's rotation if none has discrete matches (turn 0 without pipelines).
    """
    discrete = [k for est, k in chosen.values() if est.matches is not None]
    kept = list(dict.fromkeys(discrete)) or [next(iter(chosen.values()))[1] if chosen else 0]
    starts = np.cumsum([0] + [len(sources[k]) for k in kept[:-1]])
    offsets = {k: int(start) for k, start in zip(kept, starts, strict=True)}
    parts = [_unrotate_features(sources[k], k, size) for k in kept]
    if len(parts) == 1:
        features = parts[0]
    else:
        features = replace(
            parts[0],
            keypoints=np.concatenate([f.keypoints for f in parts]),
            scores=np.concatenate([f.scores for f in parts]),
            descriptors=np.concatenate([f.descriptors for f in parts]),
            dense=None,
        )
    estimates = {
        name: _unrotate_estimate(est, k, size, offsets[k] if est.matches is not None else 0)
        for name, (est, k) in chosen.items()
    }
    return features, estimates


def register_pair(
    method: FeatureMethod,
    pipelines: Mapping[str, RegistrationPipeline],
    source: np.ndarray,
    target: np.ndarray,
    rotation_search: bool = False,
) -> PairRegistration:
    """Features of both images once, then every pipeline on them.

    Args:
        source, target: (H, W) float32 images in [0, 1].
        rotation_search: also register the source rotated by 90°, 180° and 270° and keep each
            pipeline's estimate with the most inliers (see the module docstring).

    Returns:
        :class:`PairRegistration`: estimates map the unrotated source to the target.
        Exceptions propagate (:func:`predict_pair` turns them into recorded failures).
    """
    turns = QUARTER_TURNS if rotation_search else (0,)
    sources, ft = _features(method, source, target, turns)
    chosen = {
        name: _search(name, pipeline, sources, ft, source.shape, target.shape)
        for name, pipeline in pipelines.items()
    }
    fs, estimates = _exported(sources, chosen, source.shape)
    return PairRegistration(fs, ft, estimates, {n: 90 * k for n, (_, k) in chosen.items()})


def predict_pair(
    method: FeatureMethod,
    pipelines: Mapping[str, RegistrationPipeline],
    pair: ProtocolPair,
    rotation_search: bool = False,
) -> PairPrediction:
    """:func:`register_pair` on a protocol pair, timed; any failure becomes a recorded one."""
    out = PairPrediction(pair.key, pair.flight, pair.size, pair.homography, None, None, {})
    turns = QUARTER_TURNS if rotation_search else (0,)
    try:
        (sources, out.target), out.seconds_features = _timed(
            _features, method, pair.source, pair.target, turns
        )
    except Exception as err:  # a failing pair is a record, never a stop
        out.error = f"features failed: {err!r}"
        out.estimates = {name: failed_estimate(out.error) for name in pipelines}
        out.seconds = dict.fromkeys(pipelines, 0.0)
        out.rotations = dict.fromkeys(pipelines, 0)
        return out
    chosen: dict[str, tuple[Estimate, int]] = {}
    for name, pipeline in pipelines.items():
        start = time.perf_counter()
        try:
            chosen[name] = _search(
                name, pipeline, sources, out.target, pair.source.shape, pair.target.shape
            )
        except Exception as err:
            traceback.print_exc()
            chosen[name] = (failed_estimate(f"{name} pipeline failed: {err!r}"), 0)
            out.raised.add(name)
        out.seconds[name] = time.perf_counter() - start
    out.source, out.estimates = _exported(sources, chosen, pair.source.shape)
    out.rotations = {name: 90 * k for name, (_, k) in chosen.items()}
    return out


def predict(
    name: str,
    method: FeatureMethod,
    pipelines: Mapping[str, RegistrationPipeline],
    pairs: Iterable[ProtocolPair],
    total: int | None = None,
    rotation_search: bool = False,
) -> Iterator[PairPrediction]:
    """:func:`predict_pair` over the test pairs, with a progress bar."""
    with _openblas_on_one_thread():
        for pair in tqdm(pairs, total=total, desc=f"predict {name}", unit="pair"):
            yield predict_pair(method, pipelines, pair, rotation_search)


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


def _write_estimate(
    group: h5py.Group, est: Estimate, raised: bool, seconds: float, rotation: int
) -> None:
    group.attrs.update(reason=est.reason, raised=raised, seconds=seconds, rotation=rotation)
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
    rotation_search: bool = False,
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
                method=method, kind=kind, pipelines=json.dumps(list(pipelines)), not_run=not_run,
                rotation_search=rotation_search,
            )  # fmt: skip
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
                        g.create_group(name), est, name in p.raised, p.seconds.get(name, 0.0),
                        p.rotations.get(name, 0),
                    )  # fmt: skip
                count += 1
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return count


@dataclass(frozen=True)
class PredictionsFile:
    """The header of a predictions file: the method, its kind and pipelines, why it was not
    run ("" if it ran) and whether it searched the source's rotation."""

    path: Path
    method: str
    kind: str
    pipelines: list[str]
    not_run: str
    rotation_search: bool = False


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
        rotations={name: int(g[name].attrs.get("rotation", 0)) for name in pipelines},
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
                str(a["not_run"]), bool(a.get("rotation_search", False)),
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
