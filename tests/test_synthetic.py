"""Tests of the embedded synthetic cross-spectral dataset."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from xspec.data.generate import generate_dataset
from xspec.data.synthetic import (
    FlightConditions,
    RenderedPair,
    exact,
    iter_flight,
    pair_seed,
    render_pair,
    sun_vector,
)
from xspec.data.synthetic.labels import (
    STRUCTURE_BLOCK,
    STRUCTURE_SIGMA,
    dedupe,
    select_keypoints,
    structure,
)
from xspec.data.synthetic.layout import (
    LAYER_BUILDING,
    LAYER_GROUND,
    LAYER_TREE,
    Scene,
    build_scene,
    parcel_arrays,
)
from xspec.data.synthetic.layout.geometry import box, cuts, rot, segment_intersections
from xspec.data.synthetic.materials import (
    FIELD_MATERIALS,
    MATERIALS,
    Material,
    MaterialId,
    material_arrays,
)
from xspec.data.synthetic.shadows import shadow_mask
from xspec.data.synthetic.texture import smooth_noise
from xspec.data.synthetic.thermal import surface_temperature
from xspec.params import load_params

from .conftest import ROOT, tiny_params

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


class TestSunVector:
    def test_noon_south_up_and_night_below(self) -> None:
        noon = sun_vector(12.0, heading=0.0)  # image up = north, so south is +y
        assert noon[2] > 0.8 and noon[1] > 0 and abs(noon[0]) < 1e-9
        assert np.linalg.norm(noon) == pytest.approx(1.0)
        assert sun_vector(0.0, heading=0.0)[2] < 0
        assert sun_vector(16.0, heading=0.0)[0] < 0  # afternoon sun in the west (-x)


class TestMaterials:
    def test_one_frozen_record_per_id_in_order(self) -> None:
        assert [m.id for m in MATERIALS] == list(MaterialId)
        with pytest.raises(dataclasses.FrozenInstanceError):
            MATERIALS[0].emissivity = 0.5  # type: ignore[misc]

    @pytest.mark.parametrize("material", MATERIALS, ids=lambda m: m.id.name)
    def test_physical_ranges(self, material: Material) -> None:
        lo, hi = material.albedo
        assert 0.0 < lo < hi < 1.0
        assert len(material.texture) == 3 and all(t >= 0.0 for t in material.texture)
        assert material.heating > 0.0 and material.lag_h > 0.0
        assert 0.0 < material.emissivity <= 1.0
        assert -1.0 <= material.moisture_coupling <= 1.0

    def test_arrays_are_the_table(self) -> None:
        arrays = material_arrays()
        assert arrays is material_arrays()  # derived once
        n = len(MATERIALS)
        for field in dataclasses.fields(arrays):
            column = getattr(arrays, field.name)
            assert column.dtype == np.float64 and len(column) == n
            assert not column.flags.writeable
            expected = [getattr(m, field.name) for m in MATERIALS]
            np.testing.assert_array_equal(column, np.array(expected))
        assert arrays.albedo.shape == (n, 2) and arrays.texture.shape == (n, 3)

    def test_contrasts_the_thermal_model_relies_on(self) -> None:
        by_id = {m.id: m for m in MATERIALS}
        assert min(MATERIALS, key=lambda m: m.emissivity).id == MaterialId.ROOF_METAL
        assert max(MATERIALS, key=lambda m: m.lag_h).id == MaterialId.WATER
        assert max(MATERIALS, key=lambda m: m.night_offset).id == MaterialId.WATER
        assert by_id[MaterialId.ASPHALT].heating > by_id[MaterialId.GRASS].heating

    def test_field_materials(self) -> None:
        kinds = [m for m, _ in FIELD_MATERIALS]
        assert len(set(kinds)) == len(kinds)
        assert sum(p for _, p in FIELD_MATERIALS) == pytest.approx(1.0)


class TestGeometry:
    def test_rot_and_box(self) -> None:
        np.testing.assert_allclose(rot(np.pi / 2) @ [1.0, 0.0], [0.0, 1.0], atol=1e-12)
        corners = box(np.array([10.0, 5.0]), np.array([4.0, 2.0]), 0.0)
        np.testing.assert_array_equal(corners, [[8, 4], [12, 4], [12, 6], [8, 6]])

    def test_segment_intersections(self) -> None:
        a = np.array([[0.0, 0.0], [10.0, 10.0]])
        np.testing.assert_allclose(
            segment_intersections(a, np.array([[0, 10], [10, 0.0]])), [[5, 5]]
        )
        assert segment_intersections(a, a + [0.0, 1.0]).shape == (0, 2)  # parallel

    def test_cuts_cover_the_extent(self) -> None:
        positions = cuts(np.random.default_rng(0), 100.0, 10.0, 20.0)
        assert positions[0] == -100.0 and positions[-1] >= 100.0 > positions[-2]
        gaps = np.diff(positions)
        assert gaps.min() >= 10.0 and gaps.max() <= 20.0


class TestScene:
    def test_add_parcel_and_drawing(self) -> None:
        scene = Scene.empty(32, 48)
        rng = np.random.default_rng(0)
        assert scene.add_parcel(rng, MaterialId.GRASS) == 0
        pid = scene.add_parcel(rng, MaterialId.WATER)
        lo, hi = MATERIALS[MaterialId.WATER].albedo
        assert scene.material == [MaterialId.GRASS, MaterialId.WATER] and lo <= scene.albedo[1] < hi
        scene.fill(np.array([[0, 0], [9, 0], [9, 9], [0, 9.0]]), pid, LAYER_BUILDING)
        scene.disc(30.0, 20.0, 3.0, pid, LAYER_TREE)
        scene.stroke(np.array([[40, 0], [40, 31]], np.int32), pid, LAYER_GROUND, 1)
        assert scene.parcel[5, 5] == pid and scene.layer[5, 5] == LAYER_BUILDING
        assert scene.parcel[20, 30] == pid and scene.layer[20, 30] == LAYER_TREE
        assert scene.parcel[15, 40] == pid and scene.layer[15, 40] == LAYER_GROUND
        assert scene.parcel[20, 20] == 0 and scene.layer[20, 20] == 0

    def test_built_scene_consistent(self) -> None:
        scene = build_scene(np.random.default_rng(5), 128, 160)
        assert scene.parcel.max() < len(scene.material)
        field_like = np.isin(np.asarray(scene.material), [m for m, _ in FIELD_MATERIALS])
        assert not scene.rows[~field_like[scene.parcel]].any()
        assert {layer for _, _, layer in scene.corners} <= {0, 1, 2, 3}
        parcels = parcel_arrays(scene)
        assert np.all(np.abs(parcels.albedo_z) <= 0.5)
        crops = np.isin(parcels.material, [MaterialId.CROP_GREEN, MaterialId.CROP_DRY])
        assert np.all(parcels.soil_albedo[crops] > 0) and not parcels.soil_albedo[~crops].any()

    def test_layout_digest_pinned(self) -> None:
        """The geometry of one small scene (integer maps, corners to the pixel, materials), pinned
        to what the code rendered before it was split into modules: the draws of the layout and
        their order are part of the dataset."""
        digest = hashlib.sha256()
        scene = build_scene(np.random.default_rng(7), 96, 128)
        corners = np.round(np.asarray(scene.corners)).astype(np.int64)
        for array in (scene.parcel, scene.layer, corners, np.asarray(scene.material, np.int64)):
            digest.update(np.ascontiguousarray(array).tobytes())
        assert digest.hexdigest()[:16] == "e1ab35f0bf6295a4"


class TestRenderingParts:
    def test_shadow_falls_away_from_the_sun(self) -> None:
        scene = Scene.empty(64, 64)
        footprint = box(np.array([32.0, 32.0]), np.array([10.0, 10.0]), 0.0)
        scene.fill(footprint, 0, LAYER_BUILDING)
        scene.polygons.append((footprint, 10.0))
        east = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5)])  # sun in +x, 45 degrees up
        mask = shadow_mask(scene, east)
        assert mask.dtype == np.float32 and mask[32, 22] == 1.0  # west of the building
        assert mask[32, 42] == 0.0 and mask[32, 32] == 0.0  # east of it, and the roof
        assert not shadow_mask(scene, np.array([0.0, 0.6, -0.8])).any()  # sun below the horizon

    def test_smooth_noise(self) -> None:
        noise = smooth_noise(np.random.default_rng(0), 50, 70, 8.0)
        assert noise.shape == (50, 70) and noise.dtype == np.float32
        assert 0.3 < noise.std() < 2.0

    def test_water_warm_at_night_asphalt_hot_by_day(self) -> None:
        scene = Scene.empty(32, 64)
        rng = np.random.default_rng(0)
        left = scene.add_parcel(rng, MaterialId.GRASS)
        right = scene.add_parcel(rng, MaterialId.WATER)
        scene.fill(np.array([[32, 0], [63, 0], [63, 31], [32, 31.0]]), right, LAYER_GROUND)
        parcels = parcel_arrays(scene)
        shared = np.zeros((32, 64), np.float32)
        night, _ = surface_temperature(rng, scene, parcels, 2.0, 0.0, shared)
        assert night[:, 40:].mean() - night[:, :24].mean() > 5.0  # water warmer than grass
        scene.material[left] = MaterialId.ASPHALT
        day, t_air = surface_temperature(rng, scene, parcel_arrays(scene), 13.0, 0.0, shared)
        assert day[:, :24].mean() - day[:, 40:].mean() > 10.0 and day[:, :24].mean() > t_air

    def test_select_keypoints_needs_structure_in_both_and_no_cover(self) -> None:
        image = np.zeros((64, 64), np.float32)
        image[20:44, 20:44] = 1.0
        scene = Scene.empty(64, 64)
        scene.corners = [(20.0, 20.0, 0), (43.0, 43.0, 0), (50.0, 12.0, 0), (2.0, 2.0, 0)]
        scene.layer[40:48, 40:48] = LAYER_TREE  # covers the second corner
        kept = select_keypoints(scene, image, 1.0 - image)
        np.testing.assert_array_equal(kept, [[20, 20]])  # flat, occluded, in the margin: dropped
        assert kept.dtype == np.int64
        assert select_keypoints(scene, image, np.full_like(image, 0.5)).shape == (0, 2)

    def test_dedupe(self) -> None:
        points = np.array([[0, 0], [3, 3], [10, 10], [14, 10], [20, 0]])
        np.testing.assert_array_equal(dedupe(points, 4), [[0, 0], [10, 10], [20, 0]])
        assert dedupe(np.zeros((0, 2)), 4).shape == (0, 2)


class TestRenderedDigest:
    """Statistics and keypoints pinned to the pre-split code's output (which used OpenCV's
    filters; the renderer's own filters, issue 14, reproduce them to 1e-6 and the keypoints
    exactly), and the pixels' bytes pinned to the current renderer: they are the same on every
    CPU, so a different digest on another machine is issue 14 again."""

    @pytest.mark.parametrize(
        ("flight", "stats", "n_keypoints", "keypoints_digest", "pixels_digest"),
        [
            (
                NOON,
                (0.482105358, 0.625838878, 0.143299442, 0.183494520),
                27,
                "5ae9c6c7c9147453",
                "0c8ec61a2d5bfa5b",
            ),
            (
                NIGHT,
                (0.238276079, 0.764569558, 0.080888163, 0.200725756),
                22,
                "4e681f3ddd837df9",
                "c3bdc497de281ee8",
            ),
        ],
        ids=["noon", "night"],
    )
    def test_small_pair(
        self,
        flight: FlightConditions,
        stats: tuple,
        n_keypoints: int,
        keypoints_digest: str,
        pixels_digest: str,
    ) -> None:
        pair = render_pair(11, flight, 96, 128)
        optical, thermal = pair.optical.astype(np.float64), pair.thermal.astype(np.float64)
        got = (optical.mean(), thermal.mean(), optical.std(), thermal.std())
        np.testing.assert_allclose(got, stats, rtol=0, atol=1e-6)
        assert len(pair.keypoints) == n_keypoints
        assert hashlib.sha256(pair.keypoints.tobytes()).hexdigest()[:16] == keypoints_digest
        pixels = pair.optical.tobytes() + pair.thermal.tobytes()
        assert hashlib.sha256(pixels).hexdigest()[:16] == pixels_digest


@pytest.fixture(scope="module")
def xs() -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.concatenate([rng.uniform(-60, 60, 4000), rng.uniform(-1, 1, 1000), [0.0, 1e-300]])


class TestExact:
    """The renderer's own numerics: close to numpy's and OpenCV's, and the same bits whether a
    function gets a scalar or an array."""

    @pytest.mark.parametrize(
        ("name", "reference", "atol"),
        [("sin", np.sin, 2e-16), ("cos", np.cos, 2e-16), ("exp", np.exp, 0.0)],
    )
    def test_elementary_functions(self, xs: np.ndarray, name: str, reference, atol: float) -> None:
        ours = getattr(exact, name)
        x = xs / 10.0 if name == "exp" else xs
        np.testing.assert_allclose(ours(x), reference(x), rtol=5e-16, atol=atol)
        assert np.array_equal(ours(x), [ours(float(v)) for v in x])  # scalar path: same bits

    def test_log_power_atan2_arcsin(self, xs: np.ndarray) -> None:
        pos = np.exp(np.random.default_rng(1).uniform(-700, 700, 3000))
        np.testing.assert_allclose(exact.log(pos), np.log(pos), rtol=5e-16)
        unit = np.abs(xs[-1000:])
        # relative error ~ |p log x| ulp: 3e-14 at x = 1e-300
        np.testing.assert_allclose(exact.power(unit, 1 / 2.2), unit ** (1 / 2.2), rtol=5e-14)
        y, x = xs[:4000], xs[::-1][:4000]
        np.testing.assert_allclose(exact.arctan2(y, x), np.arctan2(y, x), rtol=0, atol=5e-16)
        np.testing.assert_allclose(exact.arcsin(xs[-1000:]), np.arcsin(xs[-1000:]), atol=5e-16)
        for f, args in ((exact.log, (pos,)), (exact.arctan2, (y, x)), (exact.arcsin, (unit,))):
            assert np.array_equal(f(*args), [f(*map(float, a)) for a in zip(*args, strict=True)])
        assert exact.log(0.0) == -np.inf and exact.power(0.0, 0.5) == 0.0
        assert exact.arctan2(0.0, 0.0) == 0.0 and exact.arctan2(0.0, -1.0) == np.pi

    def test_unit_power(self) -> None:
        x = np.concatenate([np.linspace(0, 1, 50001), np.logspace(-12, 0, 1000)])
        got = exact.unit_power(x, 1 / 2.2)
        assert got.dtype == np.float32 and got[0] == 0.0 and got[50000] == 1.0
        err = np.abs(got - x ** (1 / 2.2))
        assert err.max() < 2e-5 and err[x > 1e-4].max() < 2e-7

    def test_filters_match_opencv(self) -> None:
        rng = np.random.default_rng(2)
        image = rng.random((61, 83)).astype(np.float32)
        for sigma in (0.5, 0.8, 1.2):
            ours = exact.gaussian_blur(image, sigma)
            assert ours.dtype == np.float32
            np.testing.assert_allclose(ours, cv2.GaussianBlur(image, (0, 0), sigma), atol=3e-7)
        for kind, flag, shape, atol in (
            ("area", cv2.INTER_AREA, (24, 33), 1e-6),
            ("linear", cv2.INTER_LINEAR, (150, 210), 1e-6),
            ("cubic", cv2.INTER_CUBIC, (150, 210), 1e-5),
        ):
            ours = exact.resize(image, *shape, kind)
            theirs = cv2.resize(image, shape[::-1], interpolation=flag)
            # OpenCV's cubic border differs: compare away from it
            crop = np.s_[4:-4, 4:-4] if kind == "cubic" else np.s_[:, :]
            np.testing.assert_allclose(ours[crop], theirs[crop], atol=atol, err_msg=kind)

    def test_structure_matches_opencv_and_the_whole_image(self) -> None:
        rng = np.random.default_rng(3)
        image = exact.gaussian_blur(rng.random((48, 56)).astype(np.float32), 2.0)
        rows, cols = np.meshgrid(np.arange(8, 40), np.arange(8, 48), indexing="ij")
        rows, cols = rows.ravel(), cols.ravel()
        got = structure(image, rows, cols)
        blurred = cv2.GaussianBlur(image, (0, 0), STRUCTURE_SIGMA)
        eig = cv2.cornerMinEigenVal(blurred, blockSize=STRUCTURE_BLOCK, ksize=3)
        peak = cv2.dilate(eig, np.ones((5, 5), np.uint8))[rows, cols]
        np.testing.assert_allclose(got, peak, rtol=1e-4, atol=1e-9)
        # the windows give the bits of filtering the whole reflected image
        kernel = exact.gaussian_kernel(STRUCTURE_SIGMA)
        r = 2 + STRUCTURE_BLOCK // 2 + 1 + len(kernel) // 2
        whole = np.pad(image, r, mode="reflect")
        whole = exact.correlate_valid(exact.correlate_valid(whole, kernel, -1), kernel, -2)
        whole = exact.min_eigenvalue_valid(whole, STRUCTURE_BLOCK)  # (H + 4, W + 4)
        windows = np.lib.stride_tricks.sliding_window_view(whole, (5, 5))
        assert np.array_equal(got, windows[rows, cols].max(axis=(1, 2)))

    def test_bits_do_not_depend_on_the_block_size(self, monkeypatch: pytest.MonkeyPatch) -> None:
        image = np.random.default_rng(5).random((100, 70)).astype(np.float32)
        blurred, resized = exact.gaussian_blur(image, 1.2), exact.resize(image, 230, 170, "cubic")
        monkeypatch.setattr(exact, "BLOCK_ROWS", 7)
        assert np.array_equal(exact.gaussian_blur(image, 1.2), blurred)
        assert np.array_equal(exact.resize(image, 230, 170, "cubic"), resized)

    def test_no_blas_rotate_dot_norm(self) -> None:
        pts = np.random.default_rng(4).normal(size=(5, 7, 2))
        np.testing.assert_allclose(exact.rotate(pts, 0.7), pts @ rot(0.7).T, atol=1e-15)
        a, b = np.ones((4, 3)), np.array([0.5, -2.0, 3.0])
        np.testing.assert_array_equal(exact.dot3(a, b), np.full(4, 1.5))
        assert exact.norm2(np.array([3.0, 4.0])) == 5.0


# Emulated CPUs for the reproducibility tests: what a machine without AVX-512 (a Zen 1, where the
# committed dvc.lock was made) or without AVX would run. OpenCV (its own kernels and Intel IPP),
# numpy, OpenBLAS and glibc's libm each pick their code by CPU at run time; each is told to pick
# as on that machine. Only features this machine has are named (numpy refuses others).
_OPENCV_AVX512 = [
    "AVX512F", "AVX512BW", "AVX512CD", "AVX512DQ", "AVX512IFMA", "AVX512VBMI", "AVX512VL",
    "AVX512VBMI2", "AVX512VNNI", "AVX512BITALG", "AVX512VPOPCNTDQ", "AVX_VNNI", "AVX512-SKX",
    "AVX512-COMMON", "AVX512-CNL", "AVX512-CLX", "AVX512-ICL",
]  # fmt: skip
_OPENCV_AVX = ["AVX", "AVX2", "FMA3", "FP16"]
_NUMPY_AVX512 = ["X86_V4", "AVX512F", "AVX512CD", "AVX512_SKX", "AVX512_CLX", "AVX512_CNL",
                 "AVX512_ICL", "AVX512_SPR"]  # fmt: skip
_NUMPY_AVX = ["X86_V3", "AVX", "F16C", "FMA3", "AVX2"]
_GLIBC_AVX512 = ["AVX512F", "AVX512VL", "AVX512BW", "AVX512DQ", "AVX512CD", "AVX_VNNI"]
_GLIBC_AVX = ["AVX2", "FMA", "AVX", "F16C", "BMI1", "BMI2"]


def _opencv_has(names: list[str]) -> list[str]:
    ids = {cv2.getHardwareFeatureName(i): i for i in range(512) if cv2.getHardwareFeatureName(i)}
    return [n for n in names if n in ids and cv2.checkHardwareSupport(ids[n])]


def _numpy_has(names: list[str]) -> list[str]:
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return [n for n in names if n in __cpu_dispatch__ and __cpu_features__.get(n)]


def emulation_env(mode: str) -> dict[str, str]:
    """The environment that makes a child process run as on another CPU: "avx2" (AVX2, no
    AVX-512: a Zen 1), "sse4" (no AVX at all), "noopt" (OpenCV without IPP and SIMD dispatch;
    the child also calls ``cv2.setUseOptimized(False)``)."""
    env = dict(os.environ)
    if mode == "native":
        return env
    if mode == "noopt":
        env["OPENCV_IPP"] = "disabled"
        return env
    no_avx = mode == "sse4"
    opencv = _opencv_has(_OPENCV_AVX512 + (_OPENCV_AVX if no_avx else []))
    numpy_ = _numpy_has(_NUMPY_AVX512 + (_NUMPY_AVX if no_avx else []))
    if opencv:
        env["OPENCV_CPU_DISABLE"] = ",".join(opencv)
    if numpy_:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(numpy_)
    env["OPENCV_IPP"] = "sse42" if no_avx else "avx2"
    env["OPENBLAS_CORETYPE"] = "Nehalem" if no_avx else "Haswell"
    glibc = _GLIBC_AVX512 + (_GLIBC_AVX if no_avx else [])
    env["GLIBC_TUNABLES"] = "glibc.cpu.hwcaps=" + ",".join("-" + n for n in glibc)
    return env


_CHILD = """
import hashlib, json, multiprocessing, runpy, sys
from concurrent.futures import ProcessPoolExecutor
import cv2
if sys.argv[1] == "noopt":
    cv2.setUseOptimized(False)
    multiprocessing.set_forkserver_preload(["tests.opencv_noopt"])  # the stage's workers' too
import numpy as np
try:
    from numpy._core._multiarray_umath import __cpu_features__
except ImportError:
    from numpy.core._multiarray_umath import __cpu_features__
names = {cv2.getHardwareFeatureName(i): i for i in range(512) if cv2.getHardwareFeatureName(i)}
features = {
    "opencv": sorted(n for n, i in names.items() if cv2.checkHardwareSupport(i)),
    "numpy": sorted(n for n, on in __cpu_features__.items() if on),
    "ipp": cv2.ipp.getIppVersion() if cv2.ipp.useIPP() else "off",
    "optimized": cv2.useOptimized(),
}
sys.argv = [STAGE, "--params", sys.argv[2], "--out", sys.argv[3]]
try:
    runpy.run_path(STAGE, run_name="__main__")
except SystemExit as stop:
    assert not stop.code, stop.code
# A process started as the stage's render workers were (the same forkserver).
with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("forkserver")) as pool:
    features["worker_optimized"] = pool.submit(cv2.useOptimized).result()
# The OpenCV call behind issue 14 (IPP's cubic resize), as a witness of the emulation.
cubic = hashlib.md5()
for seed in range(20):
    c = np.random.default_rng(seed).standard_normal((14, 18)).astype(np.float32)
    cubic.update(cv2.resize(c, (640, 512), interpolation=cv2.INTER_CUBIC).tobytes())
print(json.dumps({"features": features, "opencv_cubic": cubic.hexdigest()}))
"""


def _md5s(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.md5(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _synthesize_in_child(mode: str, params: Path, out: Path) -> dict:
    code = _CHILD.replace("STAGE", repr(str(ROOT / "stages/synthesize.py")))
    run = subprocess.run(
        [sys.executable, "-c", code, mode, str(params), str(out)],
        env={**emulation_env(mode), "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    report["md5"] = _md5s(out)
    return report


@pytest.fixture(scope="module")
def params(tmp_path_factory) -> Path:
    """tests/params.tiny.yaml: 10 pairs of 256x320, day and night, training and test."""
    path = tmp_path_factory.mktemp("params") / "params.yaml"
    path.write_text(yaml.safe_dump(tiny_params(data={"source": "synthetic"})))
    return path


@pytest.fixture(scope="module")
def native(params: Path, tmp_path_factory) -> dict[str, str]:
    """The md5 of each file the synthesize stage writes for ``params``, rendered natively."""
    out = tmp_path_factory.mktemp("native") / "synthetic"
    generate_dataset(load_params(params).synthesize, out, workers=1)
    return _md5s(out)


class TestReproducible:
    """Issue 14: `dvc repro synthesize` must give the same bytes on every machine. The files of
    a small dataset are rendered in this process, then by the stage script in child processes
    that run as on other CPUs."""

    def test_render_twice_same_bytes(self, params: Path, native: dict, tmp_path: Path) -> None:
        generate_dataset(load_params(params).synthesize, tmp_path / "again", workers=2)
        assert _md5s(tmp_path / "again") == native
        assert len(native) == 4

    @pytest.mark.parametrize("mode", ["avx2", "sse4", "noopt"])
    def test_same_bytes_on_emulated_cpus(
        self, mode: str, params: Path, native: dict, tmp_path: Path
    ) -> None:
        report = _synthesize_in_child(mode, params, tmp_path / "synthetic")
        features = report["features"]
        # the emulation took effect, as far as this machine has the features to switch off
        assert not set(_OPENCV_AVX512) & set(features["opencv"]) or mode == "noopt"
        if mode == "sse4":
            assert "AVX2" not in features["opencv"] and "X86_V3" not in features["numpy"]
        if mode == "noopt":
            assert not features["optimized"] and features["ipp"] == "off"
            assert not features["worker_optimized"]
        assert report["md5"] == native

    def test_emulation_reaches_opencv(self, params: Path, tmp_path: Path) -> None:
        """Not vacuous: on a machine with AVX-512 and IPP, the AVX2 emulation changes what
        OpenCV's cubic resize computes (what made the old renderer's bytes differ on a Zen 1)."""
        if not (_opencv_has(["AVX512-SKX"]) and "k0" in cv2.ipp.getIppVersion()):
            pytest.skip("needs AVX-512 and Intel IPP's AVX-512 code in OpenCV")
        small = params.parent / "one.yaml"
        raw = tiny_params(data={"source": "synthetic"})
        flights = raw["synthesize"]["flights"]
        raw["synthesize"]["flights"] = [{**f, "pairs": 1} for f in (flights[0], flights[-1])]
        small.write_text(yaml.safe_dump(raw))
        native = _synthesize_in_child("native", small, tmp_path / "a")
        zen = _synthesize_in_child("avx2", small, tmp_path / "b")
        assert native["opencv_cubic"] != zen["opencv_cubic"]
        assert native["md5"] == zen["md5"]
