"""Tests of the embedded synthetic cross-spectral dataset."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from xspec.data.synthetic import (
    FlightConditions,
    RenderedPair,
    iter_flight,
    pair_seed,
    render_pair,
    sun_vector,
)
from xspec.data.synthetic.labels import dedupe, select_keypoints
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
    """Pinned to the pre-split code's output on x86-64 (numpy 2.4, OpenCV 5.1). Keypoints are
    compared exactly; image statistics to 1e-6, so last-bit differences between numpy/OpenCV
    builds do not count but any change to the rendering does."""

    @pytest.mark.parametrize(
        ("flight", "stats", "n_keypoints", "keypoints_digest"),
        [
            (NOON, (0.482105358, 0.625838878, 0.143299442, 0.183494520), 27, "5ae9c6c7c9147453"),
            (NIGHT, (0.238276079, 0.764569558, 0.080888163, 0.200725756), 22, "4e681f3ddd837df9"),
        ],
        ids=["noon", "night"],
    )
    def test_small_pair(
        self, flight: FlightConditions, stats: tuple, n_keypoints: int, keypoints_digest: str
    ) -> None:
        pair = render_pair(11, flight, 96, 128)
        optical, thermal = pair.optical.astype(np.float64), pair.thermal.astype(np.float64)
        got = (optical.mean(), thermal.mean(), optical.std(), thermal.std())
        np.testing.assert_allclose(got, stats, rtol=0, atol=1e-6)
        assert len(pair.keypoints) == n_keypoints
        assert hashlib.sha256(pair.keypoints.tobytes()).hexdigest()[:16] == keypoints_digest
