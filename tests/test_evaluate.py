"""The test protocol and the per-pair rows of the evaluation."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from xspec.data.split import read_split
from xspec.evaluation.evaluate import Rows, evaluate_method, protocol_pairs, summarise, write_rows
from xspec.methods import Features, get_method
from xspec.params import load_params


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
    assert pair.source.shape == pair.target.shape == original.optical.shape


def test_rows_and_summary(setup, tmp_path: Path) -> None:
    params, split = setup
    rows = evaluate_method(
        "sift", get_method("sift"), ["classical"], protocol_pairs(split.test, params), params
    )
    assert len(rows.registration) == len(split.test.keys) == len(rows.features)
    row = rows.registration[0]
    assert row["method"] == "sift" and row["pipeline"] == "classical"
    assert [row[f"h_gt_{i}"] for i in range(9)] == list(
        next(protocol_pairs(split.test, params)).homography.reshape(9)
    )
    summary = summarise(rows, params)
    aces = np.array([r["ace"] for r in rows.registration])
    assert summary["classical"]["success@10"] == pytest.approx(np.mean(aces < 10))
    assert summary["classical"]["pairs"] == len(aces)
    write_rows(rows, summary, tmp_path / "rows", tmp_path / "summary.json")
    with (tmp_path / "rows/registration.csv").open() as f:
        read = list(csv.DictReader(f))
    assert len(read) == len(rows.registration) and float(read[0]["ace"]) == pytest.approx(aces[0])
    assert json.loads((tmp_path / "summary.json").read_text())["classical"]["pairs"] == len(aces)


class _Broken:
    name = "broken"

    def __call__(self, image: np.ndarray) -> Features:
        raise RuntimeError("sensor on fire")


def test_a_failing_pair_is_a_failure_row(setup) -> None:
    params, split = setup
    rows = evaluate_method(
        "broken", _Broken(), ["classical"], protocol_pairs(split.test, params), params
    )
    assert len(rows.registration) == len(split.test.keys)
    assert all(r["failed"] and math.isinf(r["ace"]) for r in rows.registration)
    assert "sensor on fire" in rows.registration[0]["reason"]
    assert summarise(rows, params)["classical"]["success@25"] == 0.0


def test_openblas_runs_on_one_thread_during_the_evaluation_only(setup) -> None:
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

    with openblas.limit(limits=2):  # two threads before, whatever this machine's default
        evaluate_method(
            "rec", Recording(), ["classical"], protocol_pairs(split.test, params), params
        )
        assert threads() == [2] * len(openblas.lib_controllers)
    assert seen and all(t == [1] * len(openblas.lib_controllers) for t in seen)


def test_summary_of_nothing_is_empty() -> None:
    assert summarise(Rows(), load_params_default().evaluate) == {}


def load_params_default():
    from .conftest import ROOT

    return load_params(ROOT / "params.yaml")
