"""Test-time rotation search (xspec.evaluation.predict): the source rotated by 0/90/180/270°,
the estimate with the most inliers, composed back exactly to the unrotated source."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from xspec.cli import main
from xspec.evaluation.predict import (
    QUARTER_TURNS,
    _unrotate_estimate,
    predict_pair,
    read_predictions,
    register_pair,
    rotated_size,
    rotation_homography,
    write_predictions,
)
from xspec.evaluation.protocol import ProtocolPair
from xspec.geometry import mean_corner_error_np, transform_points_np
from xspec.methods import Features, get_method
from xspec.registration.classical import Classical
from xspec.registration.interface import Estimate

from . import dummy_pipeline  # noqa: F401 (registers "identity", a pipeline with discrete matches)
from .conftest import ROOT

SIZE = (48, 80)  # non-square (H, W)
SQUARE = 160


# --- the rotation homography ------------------------------------------------------------------


@pytest.mark.parametrize("turns", QUARTER_TURNS)
def test_rotation_homography_is_np_rot90_pixel_for_pixel(turns: int) -> None:
    image = np.random.default_rng(turns).random(SIZE)
    rotated = np.rot90(image, turns)
    assert rotated.shape == rotated_size(SIZE, turns)
    r = rotation_homography(turns, SIZE)
    assert np.array_equal(r, np.rint(r))  # integer entries: exact on pixel coordinates
    ys, xs = np.mgrid[: SIZE[0], : SIZE[1]]
    mapped = transform_points_np(r, np.c_[xs.ravel(), ys.ravel()])
    assert np.array_equal(mapped, np.rint(mapped))
    cols, rows = mapped[:, 0].astype(int), mapped[:, 1].astype(int)
    np.testing.assert_array_equal(rotated[rows, cols], image[ys.ravel(), xs.ravel()])


@pytest.mark.parametrize("turns", QUARTER_TURNS)
def test_rotation_homography_inverse_and_four_turns_are_exact(turns: int) -> None:
    r = rotation_homography(turns, SIZE)
    back = rotation_homography(-turns, rotated_size(SIZE, turns))
    assert np.array_equal(back @ r, np.eye(3)) and np.array_equal(r @ back, np.eye(3))
    full = np.eye(3)
    size = SIZE
    for _ in range(4):
        full = rotation_homography(1, size) @ full
        size = rotated_size(size, 1)
    assert np.array_equal(full, np.eye(3)) and size == SIZE
    assert np.array_equal(rotation_homography(turns + 4, SIZE), r)


@pytest.mark.parametrize("turns", QUARTER_TURNS)
def test_an_estimate_of_the_rotated_source_composes_back(turns: int) -> None:
    """H_rot = H R^-1 of the rotated source comes back as H, its source points exactly."""
    truth = np.array([[0.9, 0.1, 5.0], [-0.05, 1.1, -3.0], [1e-4, 2e-4, 1.0]])
    r = rotation_homography(turns, SIZE)
    h_rot = truth @ rotation_homography(-turns, rotated_size(SIZE, turns))
    points = np.array([[0, 0], [79, 0], [79, 47], [0, 47], [12.5, 30.25]], np.float32)
    rotated_points = transform_points_np(r, points).astype(np.float32)
    est = Estimate(h_rot / h_rot[2, 2], "", rotated_points, rotated_points, np.ones(5, bool))
    back = _unrotate_estimate(est, turns, SIZE)
    np.testing.assert_allclose(back.homography, truth, rtol=0, atol=1e-12)
    assert back.homography[2, 2] == 1.0
    np.testing.assert_array_equal(back.src_points, points)
    assert back.src_points.dtype == np.float32
    np.testing.assert_array_equal(back.dst_points, rotated_points)  # the target is not rotated
    assert mean_corner_error_np(back.homography, truth, SIZE) < 1e-9


# --- registering a pair rotated by 90° ----------------------------------------------------------


@pytest.fixture(scope="module")
def rotated_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A square synthetic visible image, its rotation by 90° shifted by (5, -3) px, and the
    true source -> target homography."""
    from xspec.data.synthetic import FlightConditions, render_pair

    source = render_pair(3, FlightConditions("noon", 12.0, "test", 1), SQUARE, SQUARE).optical
    truth = np.array([[1.0, 0, 5.0], [0, 1.0, -3.0], [0, 0, 1.0]]) @ rotation_homography(
        1, (SQUARE, SQUARE)
    )
    target = cv2.warpPerspective(source, truth, (SQUARE, SQUARE)).astype(np.float32)
    return source, target, truth


def _ace(est: Estimate, truth: np.ndarray) -> float:
    return mean_corner_error_np(est.homography, truth, (SQUARE, SQUARE))


@pytest.mark.parametrize("kind", ["sift", "xfeat"])
def test_rotation_search_registers_a_rotated_pair(rotated_pair, kind: str) -> None:
    source, target, truth = rotated_pair
    method, pipelines = get_method(kind), {"classical": Classical()}
    searched = register_pair(method, pipelines, source, target, rotation_search=True)
    plain = register_pair(method, pipelines, source, target)
    est, est0 = searched.estimates["classical"], plain.estimates["classical"]
    assert searched.rotations == {"classical": 90} and plain.rotations == {"classical": 0}
    # H maps the unrotated source onto the target: ACE against the true H (XFeat's keypoints
    # move with the 8x8 cell grid, which the (5, -3) shift does not keep).
    assert est.ok and _ace(est, truth) < (0.25 if kind == "sift" else 3.0)
    # Without the search: failed (XFeat is not rotation invariant) or worse (SIFT is).
    assert _ace(est0, truth) > 2 * _ace(est, truth) and est0.n_inliers < est.n_inliers
    if kind == "xfeat":
        assert _ace(est0, truth) > 25
    # The exported source features are in the unrotated frame and the matches index them.
    np.testing.assert_array_equal(searched.source.keypoints[est.matches[:, 0]], est.src_points)
    inside = transform_points_np(truth, est.src_points[est.inliers])
    np.testing.assert_allclose(inside, est.dst_points[est.inliers], atol=3.0)


def test_the_chosen_rotation_has_the_most_inliers(rotated_pair) -> None:
    source, target, _ = rotated_pair
    sift, classical = get_method("sift"), Classical()
    ft = sift(target)
    inliers = [
        classical(sift(np.ascontiguousarray(np.rot90(source, k))), ft, source.shape).n_inliers
        for k in QUARTER_TURNS
    ]
    out = register_pair(sift, {"classical": classical}, source, target, rotation_search=True)
    assert out.rotations["classical"] == 90 * int(np.argmax(inliers))
    assert out.estimates["classical"].n_inliers == max(inliers)


# --- the choice, the pipelines on dense maps, the export -----------------------------------------


class _Marker:
    """One keypoint per image, at its top-left pixel, its descriptor the pixel value: tells
    the rotations apart."""

    name = "marker"

    def __call__(self, image: np.ndarray) -> Features:
        return Features(np.zeros((1, 2), np.float32), np.ones(1, np.float32), image[:1, :1].copy())


class _Scripted:
    """A pipeline that answers its calls with (ok, inliers) from a script, recording the source
    size and features it was given; its single match is the source's keypoint 0."""

    def __init__(self, script: list[tuple[bool, int]]) -> None:
        self.script, self.sizes, self.seen = list(script), [], []

    def __call__(self, source: Features, target: Features, image_size) -> Estimate:
        ok, n = self.script[len(self.sizes)]
        self.sizes.append(tuple(image_size))
        self.seen.append(float(source.descriptors[0, 0]))
        h = np.eye(3) if ok else None
        inliers = np.arange(8) < n
        points = np.repeat(source.keypoints[:1], 8, axis=0)
        matches = np.zeros((8, 2), np.int64)
        return Estimate(h, "" if ok else "no", points, points, inliers, matches, np.zeros(8))


def _image(size: tuple[int, int]) -> np.ndarray:
    return np.arange(size[0] * size[1], dtype=np.float32).reshape(size) / (size[0] * size[1])


def test_a_success_beats_a_failure_and_a_tie_keeps_the_smaller_angle() -> None:
    image = _image(SIZE)
    pipeline = _Scripted([(True, 2), (False, 8), (True, 5), (True, 5)])
    out = register_pair(_Marker(), {"classical": pipeline}, image, image, rotation_search=True)
    assert out.rotations == {"classical": 180} and out.estimates["classical"].n_inliers == 5
    assert pipeline.sizes == [rotated_size(SIZE, k) for k in QUARTER_TURNS]
    corners = [np.rot90(image, k)[0, 0] for k in QUARTER_TURNS]
    assert pipeline.seen == corners  # each rotated source in turn
    # The exported keypoint is the 180° source's (0, 0), i.e. the source's bottom-right pixel.
    np.testing.assert_array_equal(out.source.keypoints, [[SIZE[1] - 1, SIZE[0] - 1]])


def test_pipelines_on_dense_maps_try_all_four_rotations() -> None:
    """The weighted pipeline takes source maps of another size than the target's (a 90°-rotated
    non-square source), so every pipeline tries all four rotations."""
    for size in (SIZE, (64, 64)):
        image = _image(size)
        weighted, classical = _Scripted([(True, 1)] * 4), _Scripted([(True, 1)] * 4)
        pipelines = {"weighted": weighted, "classical": classical}
        register_pair(_Marker(), pipelines, image, image, rotation_search=True)
        assert weighted.sizes == [rotated_size(size, k) for k in QUARTER_TURNS]
        assert classical.sizes == [rotated_size(size, k) for k in QUARTER_TURNS]


def test_pipelines_that_choose_different_rotations_export_both(tmp_path: Path) -> None:
    """Each pipeline keeps its own best rotation; the exported source features hold the
    features of both rotations (in the unrotated frame) and each pipeline's matches index its
    own; the predictions file records the angles and the search."""
    image = _image(SIZE)
    a = _Scripted([(True, 1), (True, 6), (True, 1), (True, 1)])
    b = _Scripted([(True, 1), (True, 1), (True, 1), (True, 7)])
    pair = ProtocolPair("p0", "f", image, image, image, np.eye(3))
    p = predict_pair(_Marker(), {"classical": a, "identity": b}, pair, rotation_search=True)
    assert p.rotations == {"classical": 90, "identity": 270}
    assert len(p.source) == 2
    for name, turns in (("classical", 1), ("identity", 3)):
        est = p.estimates[name]
        np.testing.assert_array_equal(p.source.keypoints[est.matches[:, 0]], est.src_points)
        expected = transform_points_np(
            rotation_homography(-turns, rotated_size(SIZE, turns)), [[0, 0]]
        )
        np.testing.assert_array_equal(est.src_points[0], expected[0])
    assert p.seconds_features > 0 and all(s > 0 for s in p.seconds.values())
    path = tmp_path / "predictions.h5"
    write_predictions(path, "m", "marker", ["classical", "identity"], [p], rotation_search=True)
    (back,) = read_predictions(path)
    assert back.rotations == p.rotations
    np.testing.assert_array_equal(back.source.keypoints, p.source.keypoints)


def test_without_search_nothing_changes(rotated_pair) -> None:
    source, target, _ = rotated_pair
    sift, classical = get_method("sift"), Classical()
    fs, ft = sift(source), sift(target)
    direct = classical(fs, ft, source.shape)
    out = register_pair(sift, {"classical": classical}, source, target)
    np.testing.assert_array_equal(out.source.keypoints, fs.keypoints)
    np.testing.assert_array_equal(out.estimates["classical"].homography, direct.homography)
    np.testing.assert_array_equal(out.estimates["classical"].matches, direct.matches)


# --- xspec register --rotation-search -------------------------------------------------------------


def _png(path: Path, image: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), np.clip(np.rint(image * 255), 0, 255).astype(np.uint8))
    return path


def test_register_offers_rotation_search(rotated_pair, tmp_path: Path, capsys) -> None:
    source, target, truth = rotated_pair
    a, b = _png(tmp_path / "a.png", source), _png(tmp_path / "b.png", target)
    params = str(ROOT / "params.yaml")
    for flag, angle in (("--rotation-search", 90), ("--no-rotation-search", 0)):
        out = tmp_path / flag
        code = main(["register", str(a), str(b), "--method", "sift", "--params", params,
                     "--out", str(out), flag])  # fmt: skip
        assert code == 0, capsys.readouterr().err
        record = json.loads((out / "homography.json").read_text())
        assert record["rotation_search"] is (angle == 90) and record["rotation"] == angle
    searched = json.loads((tmp_path / "--rotation-search/homography.json").read_text())
    assert mean_corner_error_np(np.array(searched["H"]), truth, source.shape) < 0.5
    assert "rotated by 90 degrees" in capsys.readouterr().out
    # sift_rot, an evaluate.methods entry, searches by default.
    out = tmp_path / "entry"
    assert main(["register", str(a), str(b), "--method", "sift_rot", "--params", params,
                 "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "homography.json").read_text())["rotation"] == 90


def test_register_weighted_with_rotation_search(tmp_path: Path, capsys) -> None:
    """A checkpoint on the weighted pipeline with the search, on non-square images: the 90°
    rotations register a 96 x 64 source on the 64 x 96 target."""
    import torch

    from xspec.model.io import save_weights
    from xspec.model.network import MultiPoint

    torch.manual_seed(0)
    checkpoint = tmp_path / "tiny.pt"
    save_weights(checkpoint, MultiPoint(width=0.125, descriptor_dim=16))
    image = _image((64, 96))
    a, b = _png(tmp_path / "a.png", image), _png(tmp_path / "b.png", np.rot90(image).copy())
    code = main(["register", str(a), str(b), "--method", str(checkpoint), "--pipeline",
                 "weighted", "--params", str(ROOT / "params.yaml"), "--out", str(tmp_path / "o"),
                 "--rotation-search"])  # fmt: skip
    record = json.loads((tmp_path / "o/homography.json").read_text())
    assert record["rotation"] in (0, 90, 180, 270) and record["n_matches"] == (64 // 8) * (96 // 8)
    assert code == 0 or "failed" in capsys.readouterr().err
