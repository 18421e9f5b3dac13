"""The evaluation: protocol, predictions exported once, per-pair scores, and the registries."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from xspec.data.split import read_split
from xspec.errors import UserError
from xspec.evaluation.predict import predict, read_header, read_predictions, write_predictions
from xspec.evaluation.protocol import protocol_pairs
from xspec.evaluation.score import score, score_file
from xspec.methods import Features, get_method
from xspec.params import load_params, validate_params
from xspec.registration.interface import build_pipelines

from . import dummy_method, dummy_pipeline  # noqa: F401 (they register themselves)
from .conftest import ROOT


@pytest.fixture(scope="module")
def setup(small_study: dict):
    params = load_params(small_study["params"])
    return params.evaluate, read_split(small_study["split"])


def test_one_seeded_homography_per_pair_for_every_method(setup) -> None:
    params, split = setup
    first = [p.homography for p in protocol_pairs(split.test, params)]
    again = [p.homography for p in protocol_pairs(split.test, params)]
    assert len(first) == len(split.test.keys)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not np.allclose(first[0], first[1])
    other = params.model_copy(update={"seed": params.seed + 1})
    assert not np.allclose(first[0], next(protocol_pairs(split.test, other)).homography)


def test_source_is_the_unwarped_thermal_image(setup) -> None:
    from xspec.data.hdf5 import read_pair

    params, split = setup
    pair = next(protocol_pairs(split.test, params))
    original = read_pair(split.test.images, pair.key)
    np.testing.assert_array_equal(pair.source, original.thermal)
    np.testing.assert_array_equal(pair.other, original.optical)
    assert pair.source.shape == pair.target.shape == original.optical.shape


def _predict(setup, method, pipelines: list[str], tmp_path: Path, name: str = "m") -> Path:
    params, split = setup
    built = build_pipelines(pipelines, params)
    out = tmp_path / name / "predictions.h5"
    write_predictions(
        out,
        name,
        "kind",
        pipelines,
        predict(name, method, built, protocol_pairs(split.test, params)),
    )
    return out


def test_predictions_round_trip_and_score(setup, tmp_path: Path) -> None:
    params, split = setup
    path = _predict(setup, get_method("sift"), ["classical"], tmp_path, "sift")
    header = read_header(path)
    assert (header.method, header.pipelines, header.not_run) == ("sift", ["classical"], "")
    stored = list(read_predictions(path))
    assert [p.key for p in stored] == list(split.test.keys)  # protocol order
    fresh = list(predict("sift", get_method("sift"), build_pipelines(["classical"], params),
                         protocol_pairs(split.test, params)))  # fmt: skip
    for a, b in zip(stored, fresh, strict=True):
        np.testing.assert_array_equal(a.source.keypoints, b.source.keypoints)
        ea, eb = a.estimates["classical"], b.estimates["classical"]
        np.testing.assert_array_equal(ea.matches, eb.matches)
        np.testing.assert_array_equal(ea.distances, eb.distances)
        np.testing.assert_array_equal(ea.inliers, eb.inliers)
        assert (ea.homography is None) == (eb.homography is None)
        if ea.homography is not None:
            np.testing.assert_array_equal(ea.homography, eb.homography)
    # Scores of the stored predictions equal those of the fresh ones.
    from_file = score_file(path, params.thresholds, tmp_path / "scores")
    direct = score("sift", fresh, params.thresholds)
    assert [r["ace"] for r in from_file.registration] == [r["ace"] for r in direct.registration]
    assert from_file.matches == direct.matches and from_file.features == direct.features
    assert len(from_file.registration) == len(split.test.keys) == len(from_file.features)
    row = from_file.registration[0]
    assert [row[f"h_gt_{i}"] for i in range(9)] == list(stored[0].homography_gt.reshape(9))
    with (tmp_path / "scores/registration.csv").open() as f:
        read = list(csv.DictReader(f))
    assert float(read[0]["ace"]) == pytest.approx(row["ace"])
    assert json.loads((tmp_path / "scores/method.json").read_text()) == {"not_run": None}


def test_xfeat_through_predict_and_score(setup, tmp_path: Path) -> None:
    """The xfeat entry of the tiny params, as the predict stage builds it, then score."""
    from xspec.methods.registry import build_method

    params, split = setup
    spec = params.methods["xfeat"]
    assert (spec.kind, spec.pipelines, spec.rotation_search) == ("xfeat", ["classical"], False)
    path = _predict(setup, build_method("xfeat", spec, params.fast_inference), spec.pipelines,
                    tmp_path, "xfeat")  # fmt: skip
    stored = list(read_predictions(path))
    assert all(0 < len(p.source) <= 4096 and p.error == "" for p in stored)
    rows = score_file(path, params.thresholds, tmp_path / "scores")
    assert len(rows.registration) == len(rows.features) == len(split.test.keys)
    assert all(r["seconds_features"] > 0 for r in rows.registration)
    assert rows.matches and all(r["n_matches"] > 0 for r in rows.registration)


def test_rotation_search_through_predict_and_score(setup, tmp_path: Path) -> None:
    """With the search the seconds include all four rotations; the rows are scored as
    usual."""
    params, split = setup
    pipelines = build_pipelines(["classical"], params)
    pairs = list(protocol_pairs(split.test, params))
    plain = list(predict("sift", get_method("sift"), pipelines, pairs))
    searched = list(predict("sift", get_method("sift"), pipelines, pairs, rotation_search=True))
    assert all(p.rotations["classical"] in (0, 90, 180, 270) for p in searched)
    assert sum(p.seconds_features for p in searched) > sum(p.seconds_features for p in plain)
    for a, b in zip(plain, searched, strict=True):
        ea, eb = a.estimates["classical"], b.estimates["classical"]
        assert eb.n_inliers >= ea.n_inliers  # 0° is one of the tries
        if b.rotations["classical"] == 0:
            np.testing.assert_array_equal(a.source.keypoints, b.source.keypoints)
    out = tmp_path / "rot/predictions.h5"
    write_predictions(out, "sift_rot", "sift", ["classical"], searched, rotation_search=True)
    assert read_header(out).rotation_search
    plain_file = _predict(setup, get_method("sift"), ["classical"], tmp_path)
    assert not read_header(plain_file).rotation_search
    rows = score_file(out, params.thresholds, tmp_path / "scores")
    assert len(rows.registration) == len(rows.features) == len(split.test.keys)


def test_thresholds_change_scores_not_predictions(setup, tmp_path: Path) -> None:
    params, _ = setup
    path = _predict(setup, get_method("sift"), ["classical"], tmp_path)
    loose = score_file(
        path, params.thresholds.model_copy(update={"correct_px": 50.0}), tmp_path / "a"
    )
    strict = score_file(
        path, params.thresholds.model_copy(update={"correct_px": 0.01}), tmp_path / "b"
    )
    for key in ("correct", "correct_source"):
        assert sum(m[key] for m in loose.matches) > sum(m[key] for m in strict.matches)
    for key in ("n_gt_source", "n_gt_target"):  # mAP's recall denominators follow correct_px
        assert sum(f[key] for f in loose.features) > sum(f[key] for f in strict.features)
    assert [r["ace"] for r in loose.registration] == [r["ace"] for r in strict.registration]


class _Broken:
    name = "broken"

    def __call__(self, image: np.ndarray) -> Features:
        raise RuntimeError("sensor on fire")


def test_a_failing_pair_is_a_failure_row(setup, tmp_path: Path) -> None:
    _, split = setup
    path = _predict(setup, _Broken(), ["classical"], tmp_path)
    rows = score_file(path, setup[0].thresholds, tmp_path / "scores")
    assert len(rows.registration) == len(split.test.keys)
    assert all(r["failed"] and math.isinf(r["ace"]) for r in rows.registration)
    assert "sensor on fire" in rows.registration[0]["reason"]
    assert rows.features == [] and rows.matches == []


def test_a_method_not_run_has_no_pairs(tmp_path: Path) -> None:
    path = tmp_path / "predictions.h5"
    write_predictions(path, "superpoint", "superpoint", ["classical"], [], not_run="no weights")
    assert read_header(path).not_run == "no weights"
    assert list(read_predictions(path)) == []


def test_missing_predictions_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="nope.h5: predictions not found"):
        read_header(tmp_path / "nope.h5")
    (tmp_path / "junk.h5").write_text("not hdf5")
    with pytest.raises(UserError, match="junk.h5: not a predictions file"):
        read_header(tmp_path / "junk.h5")


def test_a_method_and_a_pipeline_added_in_one_file_each(setup, tmp_path: Path) -> None:
    """tests/dummy_method.py and tests/dummy_pipeline.py register themselves; params accept
    them and they run through predict and score like the built-in ones."""
    params, split = setup
    raw = yaml.safe_load((ROOT / "tests/params.tiny.yaml").read_text())
    raw["evaluate"]["methods"] = {
        "grid": {"kind": "grid", "source": "tests/dummy_method.py",
                 "pipelines": ["identity", "classical"], "options": {"step": 8}},
    }  # fmt: skip
    raw["report"] = {"match_methods": ["grid"]}
    raw["second_test"]["methods"] = ["grid"]
    spec = validate_params(raw).evaluate.methods["grid"]
    method = get_method(spec.kind, **spec.options)
    path = _predict(setup, method, spec.pipelines, tmp_path, "grid")
    rows = score_file(path, params.thresholds, tmp_path / "scores")
    identity = [r for r in rows.registration if r["pipeline"] == "identity"]
    assert len(identity) == len(split.test.keys)
    assert all(r["n_inliers"] == r["n_matches"] > 0 for r in identity)
    ace = [r["ace"] for r in identity]
    assert all(math.isfinite(a) and a > 0 for a in ace)  # the identity is not the truth
    assert len(rows.features) == len(split.test.keys)  # the classical pipeline's features
    raw["evaluate"]["methods"]["grid"]["options"] = {"stride": 8}
    with pytest.raises(UserError, match="grid.*stride"):
        validate_params(raw)
    raw["evaluate"]["methods"]["grid"]["options"] = {}
    raw["evaluate"]["methods"]["grid"]["pipelines"] = ["weighted"]
    with pytest.raises(UserError, match="weighted pipeline needs a learned method"):
        validate_params(raw)
    raw["evaluate"]["methods"]["grid"]["pipelines"] = ["nope"]
    with pytest.raises(UserError, match="'nope' is not a pipeline; known: .*classical"):
        validate_params(raw)


def test_openblas_runs_on_one_thread_during_the_predictions_only(setup) -> None:
    from threadpoolctl import ThreadpoolController

    openblas = ThreadpoolController().select(internal_api="openblas")
    if not openblas.lib_controllers:
        pytest.skip("numpy and OpenCV use no OpenBLAS here")

    def threads() -> list[int]:
        return [lib.num_threads for lib in openblas.lib_controllers]

    params, split = setup
    seen: list[list[int]] = []

    class Recording(_Broken):
        def __call__(self, image: np.ndarray) -> Features:
            seen.append(threads())
            return super().__call__(image)

    pipelines = build_pipelines(["classical"], params)
    with openblas.limit(limits=2):  # two threads before, whatever this machine's default
        list(predict("rec", Recording(), pipelines, protocol_pairs(split.test, params)))
        assert threads() == [2] * len(openblas.lib_controllers)
    assert seen and all(t == [1] * len(openblas.lib_controllers) for t in seen)
