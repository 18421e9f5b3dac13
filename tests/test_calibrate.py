"""The domain-gap calibration runs the evaluation's protocol, SIFT method and score."""

from __future__ import annotations

import math

import numpy as np
import pytest

from xspec.data.calibrate import main, measure_domain_gap, visible_to_visible
from xspec.data.split import read_split
from xspec.evaluation.predict import predict
from xspec.evaluation.protocol import protocol_pairs
from xspec.evaluation.score import score
from xspec.methods import get_method
from xspec.params import load_params
from xspec.registration.interface import build_pipelines


def test_thermal_to_visible_is_the_evaluations_sift_row(small_study: dict) -> None:
    params = load_params(small_study["params"]).evaluate
    split = read_split(small_study["split"])
    result = measure_domain_gap(protocol_pairs(split.test, params), params)
    predictions = predict(
        "sift", get_method("sift"), build_pipelines(["classical"], params),
        protocol_pairs(split.test, params),
    )  # fmt: skip
    rows = score("sift", predictions, params.thresholds).registration
    assert result["pairs"] == len(rows) == len(split.test.keys)
    np.testing.assert_array_equal(result["thermal-visible"]["ace"], [r["ace"] for r in rows])
    for eps, share in result["thermal-visible"]["success"].items():
        assert share == pytest.approx(np.mean([r["ace"] < eps for r in rows]))


def test_visible_to_visible_uses_the_unwarped_visible_source(small_study: dict) -> None:
    params = load_params(small_study["params"]).evaluate
    pair = next(protocol_pairs(read_split(small_study["split"]).test, params))
    vv = visible_to_visible(pair)
    np.testing.assert_array_equal(vv.source, pair.other)
    assert vv.target is pair.target and vv.homography is pair.homography


def test_main_prints_both_cases(small_study: dict, capsys) -> None:
    params = load_params(small_study["params"])
    assert main(["--params", str(small_study["params"]), "--pairs", "1"]) == 0
    out = capsys.readouterr().out
    assert params.data.test_images in out and "1 pairs" in out
    assert "visible-visible" in out and "thermal-visible" in out and "@10" in out


def test_missing_images_name_the_file(small_study: dict, tmp_path, capsys) -> None:
    from xspec.errors import reports_user_errors

    code = reports_user_errors(main)(
        ["--params", str(small_study["params"]), "--images", str(tmp_path / "none.hdf5")]
    )
    assert code == 2 and "none.hdf5: no test image file" in capsys.readouterr().err


def test_no_pairs_give_nan_medians(small_study: dict) -> None:
    params = load_params(small_study["params"]).evaluate
    result = measure_domain_gap([], params)
    assert result["pairs"] == 0 and math.isnan(result["thermal-visible"]["median_ace"])
