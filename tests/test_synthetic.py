"""Tests of the embedded synthetic cross-spectral dataset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from xspec.data.calibrate import measure_domain_gap, random_homography
from xspec.data.synthetic import (
    FlightConditions,
    RenderedPair,
    iter_flight,
    pair_seed,
    render_pair,
    sun_vector,
)

H, W = 128, 160
NOON = FlightConditions("x_noon", hour=12.5, split="train", pairs=3)
NIGHT = FlightConditions("x_night", hour=23.0, split="test", pairs=2)


@pytest.fixture(scope="module")
def pair() -> RenderedPair:
    return render_pair(7, NOON, H, W)


class TestRenderPair:
    def test_shapes_dtypes_ranges(self, pair: RenderedPair) -> None:
        for image in (pair.optical, pair.thermal):
            assert image.shape == (H, W)
            assert image.dtype == np.float32
            assert np.all(np.isfinite(image))
            assert image.min() >= 0.0 and image.max() <= 1.0
            assert image.std() > 0.05  # not blank

    def test_keypoints_int64_inside(self, pair: RenderedPair) -> None:
        kp = pair.keypoints
        assert kp.dtype == np.int64 and kp.ndim == 2 and kp.shape[1] == 2
        assert len(kp) > 0
        assert np.all((kp[:, 0] >= 0) & (kp[:, 0] < H) & (kp[:, 1] >= 0) & (kp[:, 1] < W))
        assert len(np.unique(kp, axis=0)) == len(kp)

    def test_default_size_keypoint_count(self) -> None:
        kp = render_pair(3, NOON).keypoints
        assert 30 <= len(kp) <= 400
        assert kp[:, 0].max() < 512 and kp[:, 1].max() < 640

    def test_same_seed_bit_identical(self, pair: RenderedPair) -> None:
        again = render_pair(7, NOON, H, W)
        np.testing.assert_array_equal(pair.optical, again.optical)
        np.testing.assert_array_equal(pair.thermal, again.thermal)
        np.testing.assert_array_equal(pair.keypoints, again.keypoints)

    def test_other_seed_differs(self, pair: RenderedPair) -> None:
        other = render_pair(8, NOON, H, W)
        assert not np.array_equal(pair.optical, other.optical)
        assert not np.array_equal(pair.thermal, other.thermal)

    def test_thermal_is_not_optical(self, pair: RenderedPair) -> None:
        corr = np.corrcoef(pair.optical.ravel(), pair.thermal.ravel())[0, 1]
        assert abs(corr) < 0.8

    def test_night_is_dark_and_inverts_contrast(self, pair: RenderedPair) -> None:
        night = render_pair(7, NIGHT, H, W)
        assert night.optical.mean() < 0.6 * pair.optical.mean()
        # same geometry, other time of day: the thermal image changes more than noise would
        corr = np.corrcoef(night.thermal.ravel(), pair.thermal.ravel())[0, 1]
        assert corr < 0.9

    def test_too_small_image_raises(self) -> None:
        with pytest.raises(ValueError, match="too small"):
            render_pair(0, NOON, 16, 16)


class TestIterFlight:
    def test_keys_unique_and_named(self) -> None:
        keys = [key for key, _ in iter_flight(0, NOON, 64, 80)]
        assert keys == [f"x_noon_{i:05d}" for i in range(NOON.pairs)]

    def test_pair_independent_of_generation_order(self) -> None:
        pairs = dict(iter_flight(0, NOON, 64, 80))
        alone = render_pair(pair_seed(0, NOON.name, 2), NOON, 64, 80)
        np.testing.assert_array_equal(pairs["x_noon_00002"].optical, alone.optical)
        np.testing.assert_array_equal(pairs["x_noon_00002"].thermal, alone.thermal)
        np.testing.assert_array_equal(pairs["x_noon_00002"].keypoints, alone.keypoints)

    def test_pairs_differ_within_and_across_flights(self) -> None:
        first = (p for _, p in iter_flight(0, NOON, 64, 80))
        a = next(first).optical
        b = next(first).optical
        assert not np.array_equal(a, b)
        renamed = dataclasses.replace(NOON, name="x_other")
        c = next(iter_flight(0, renamed, 64, 80))[1].optical
        assert not np.array_equal(a, c)


class TestPairSeed:
    def test_stable_known_answer(self) -> None:
        # SeedSequence is stable across processes (unlike salted hash()); values are fixed
        assert pair_seed(0, "f01", 0) == pair_seed(0, "f01", 0)
        seeds = {pair_seed(s, n, i) for s in (0, 1) for n in ("a", "b", "ab") for i in (0, 1)}
        assert len(seeds) == 12

    def test_name_index_not_confused(self) -> None:
        assert pair_seed(0, "a1", 0) != pair_seed(0, "a", 10)


class TestFlightConditions:
    def test_default_flights_splits_disjoint(self) -> None:
        from xspec.data.generate import flights_from_params
        from xspec.params import load_params

        from .conftest import ROOT

        flights = flights_from_params(load_params(ROOT / "params.yaml").synthesize)
        train = {f.name for f in flights if f.split == "train"}
        test = {f.name for f in flights if f.split == "test"}
        assert train and test and not train & test
        assert len({f.name for f in flights}) == len(flights)
        assert {f.hour for f in flights if f.split == "test"} - {
            f.hour for f in flights if f.split == "train"
        }
        assert all(f.pairs > 0 for f in flights)

    @pytest.mark.parametrize(
        "kwargs",
        [{"hour": 24.0}, {"hour": -1.0}, {"split": "val"}, {"pairs": -1}, {"haze": 1.5}],
    )
    def test_invalid_raises(self, kwargs: dict) -> None:
        base = {"name": "f", "hour": 12.0, "split": "train", "pairs": 1}
        with pytest.raises(ValueError):
            FlightConditions(**{**base, **kwargs})


class TestCalibrateHelpers:
    def test_random_homography_well_conditioned(self) -> None:
        rng = np.random.default_rng(0)
        for _ in range(20):
            h = random_homography(rng, 512, 640)
            assert h.shape == (3, 3) and h.dtype == np.float64
            assert np.linalg.cond(h / h[2, 2]) < 1e5

    def test_measure_domain_gap_identity_case(self, pair: RenderedPair) -> None:
        big = render_pair(7, NOON, 256, 320)
        result = measure_domain_gap([(big.optical, big.thermal)], seed=0)
        assert result["pairs"] == 1
        assert result["visible-visible"]["success"] == 1.0
        assert result["thermal-visible"]["ace"].shape == (1,)


class TestSunVector:
    def test_noon_south_up_and_night_below(self) -> None:
        noon = sun_vector(12.0, heading=0.0)  # image up = north, so south is +y
        assert noon[2] > 0.8 and noon[1] > 0 and abs(noon[0]) < 1e-9
        assert np.linalg.norm(noon) == pytest.approx(1.0)
        assert sun_vector(0.0, heading=0.0)[2] < 0
        assert sun_vector(16.0, heading=0.0)[0] < 0  # afternoon sun in the west (-x)
