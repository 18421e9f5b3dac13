"""Feature methods: shapes and dtypes, LGHD invariances, SuperPoint weights, learned checkpoints,
the registry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from xspec.data.synthetic import FlightConditions, render_pair
from xspec.errors import UserError
from xspec.methods import METHODS, Features, MethodNotRun, get_method, lghd_descriptors
from xspec.methods.lghd import DIM as LGHD_DIM
from xspec.methods.lghd import PAD, orientation_maps
from xspec.methods.superpoint import SuperPointNet
from xspec.model.io import save_weights
from xspec.model.network import MultiPoint, logits_to_heatmap

H, W = 128, 160


@pytest.fixture(scope="module")
def pair():
    return render_pair(3, FlightConditions("t", 12.0, "test", 1), H, W)


@pytest.fixture(scope="module")
def image(pair) -> np.ndarray:
    return pair.optical


@pytest.fixture(scope="module")
def superpoint_weights(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sp") / "superpoint_random.pth"
    torch.save(SuperPointNet().state_dict(), path)
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("mp") / "multipoint.pt"
    save_weights(path, MultiPoint(width=0.25))
    return path


def check_features(f: Features, dim: int, binary: bool = False) -> None:
    n = len(f.keypoints)
    assert f.keypoints.shape == (n, 2) and f.keypoints.dtype == np.float32
    assert f.scores.shape == (n,) and f.scores.dtype == np.float32
    assert f.descriptors.shape == (n, dim)
    assert f.descriptors.dtype == (np.uint8 if binary else np.float32)
    assert f.binary is binary
    if n:
        assert (f.keypoints >= 0).all()
        assert (f.keypoints[:, 0] <= W - 1).all() and (f.keypoints[:, 1] <= H - 1).all()


def grating(degrees: float, wavelength: float = 6.0, size: int = 96) -> np.ndarray:
    """(size, size) float32 sinusoid varying along the direction ``degrees`` (y pointing up)."""
    yy, xx = np.mgrid[:size, :size]
    t = np.radians(degrees)
    phase = 2 * np.pi * (xx * np.cos(t) - yy * np.sin(t)) / wavelength
    return (0.5 + 0.4 * np.sin(phase)).astype(np.float32)


class TestClassical:
    @pytest.mark.parametrize(("name", "dim"), [("sift", 128), ("lghd", LGHD_DIM)])
    def test_float_shapes(self, image, name, dim):
        f = get_method(name)(image)
        assert len(f) > 10
        check_features(f, dim)
        assert f.dense is None

    def test_orb_is_binary(self, image):
        f = get_method("orb", nfeatures=100)(image)
        assert 10 < len(f) <= 100
        check_features(f, 32, binary=True)

    @pytest.mark.parametrize(("name", "dim", "binary"), [("sift", 128, False), ("orb", 32, True)])
    def test_blank_image_gives_no_features(self, name, dim, binary):
        f = get_method(name)(np.full((H, W), 0.5, np.float32))
        assert len(f) == 0
        check_features(f, dim, binary)

    def test_sift_options_reach_opencv(self, image):
        assert len(get_method("sift", nfeatures=20)(image)) <= 25  # SIFT may keep ties

    def test_bad_opencv_option(self):
        with pytest.raises(UserError, match="sift"):
            get_method("sift", no_such_option=1)

    def test_rejects_colour_image(self):
        with pytest.raises(UserError, match="orb.*shape"):
            get_method("orb")(np.zeros((H, W, 3), np.float32))


class TestLghd:
    def test_descriptor_layout(self, image):
        points = np.array([[40.0, 50.0], [100.0, 60.0], [2.0, 3.0]], np.float32)
        d = lghd_descriptors(image, points)
        assert d.shape == (3, 384) and d.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-5)
        per_scale = np.linalg.norm(d.reshape(3, 4, 96), axis=-1)
        np.testing.assert_allclose(per_scale, 0.5, rtol=1e-5)  # each scale L2-normalised, / 2

    def test_brightness_contrast_invariance(self, pair):
        points = get_method("lghd")(pair.thermal).keypoints  # fixed keypoints for both images
        for img in (pair.optical, pair.thermal):
            changed = img * 0.6 + 0.25  # stays inside [0, 1]
            assert changed.min() >= 0 and changed.max() <= 1
            np.testing.assert_allclose(
                lghd_descriptors(changed, points), lghd_descriptors(img, points), atol=1e-2
            )

    def test_differs_between_patches(self, image):
        d = lghd_descriptors(image, np.array([[40.0, 40.0], [120.0, 90.0]]))
        assert np.linalg.norm(d[0] - d[1]) > 0.1
        other = render_pair(4, FlightConditions("t", 12.0, "test", 1), H, W).optical
        assert np.linalg.norm(lghd_descriptors(other, [[40.0, 40.0]])[0] - d[0]) > 0.1

    @pytest.mark.parametrize(("degrees", "label"), [(0, 0), (30, 1), (60, 2), (90, 3)])
    def test_orientation_of_a_grating(self, degrees, label):
        inner = slice(PAD + 16, -PAD - 16)  # away from the reflected borders
        maps = orientation_maps(grating(degrees))[1:3, inner, inner]  # scales near wavelength 6
        assert (maps == label).all()
        d = lghd_descriptors(grating(degrees), [[48.0, 48.0]]).reshape(4, 16, 6)
        assert (d[1:3].argmax(-1) == label).all()

    def test_border_keypoints_dropped(self, image):
        f = get_method("lghd", border=20)(image)
        assert (f.keypoints >= 20).all()
        assert (f.keypoints[:, 0] <= W - 21).all() and (f.keypoints[:, 1] <= H - 21).all()
        assert len(get_method("lghd", border=0)(image)) > len(f)

    def test_max_keypoints_keeps_strongest(self, image):
        every = get_method("lghd", max_keypoints=None)(image)
        few = get_method("lghd", max_keypoints=10)(image)
        assert len(few) == 10
        assert few.scores.min() >= np.sort(every.scores)[-10]

    def test_empty(self):
        assert lghd_descriptors(np.zeros((H, W), np.float32), np.zeros((0, 2))).shape == (0, 384)
        check_features(get_method("lghd")(np.full((H, W), 0.5, np.float32)), LGHD_DIM)


class TestSuperPoint:
    @pytest.mark.parametrize("weights", [None, "/nonexistent/superpoint_v1.pth"])
    def test_not_run_without_weights(self, weights):
        with pytest.raises(MethodNotRun, match="superpoint.*superpoint_v1.pth"):
            get_method("superpoint", weights=weights)
        assert issubclass(MethodNotRun, UserError)

    def test_wrong_file_named(self, tmp_path, checkpoint):
        with pytest.raises(MethodNotRun, match=str(checkpoint)):
            get_method("superpoint", weights=checkpoint)
        junk = tmp_path / "junk.pth"
        junk.write_text("not torch")
        with pytest.raises(MethodNotRun, match="junk.pth"):
            get_method("superpoint", weights=junk)

    def test_runs_with_random_weights(self, image, superpoint_weights):
        f = get_method("superpoint", weights=str(superpoint_weights), threshold=0.0)(image)
        assert len(f) > 10
        check_features(f, 256)
        np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, rtol=1e-5)
        assert (f.keypoints >= 4).all()  # the 4 px border is removed

    def test_any_image_size(self, image, superpoint_weights):
        f = get_method("superpoint", weights=superpoint_weights, threshold=0.0)(image[:100, :150])
        assert len(f) > 0
        assert (f.keypoints[:, 0] < 150).all() and (f.keypoints[:, 1] < 100).all()


class TestLearned:
    def test_threshold_controls_detections(self, pair, checkpoint):
        every = get_method("learned", checkpoint=checkpoint, threshold=0.0)(pair.thermal)
        assert len(every) > 100
        check_features(every, 64)
        higher = float(np.median(every.scores))
        some = get_method("learned", checkpoint=checkpoint, threshold=higher)(pair.thermal)
        assert 0 < len(some) < len(every)
        assert (some.scores >= higher).all()

    def test_dense_and_scores(self, image, checkpoint):
        f = get_method("learned", checkpoint=checkpoint, threshold=0.0)(image)
        assert f.dense["logits"].shape == (1, 65, H // 8, W // 8)
        assert f.dense["descriptors"].shape == (1, 64, H // 8, W // 8)
        heatmap = logits_to_heatmap(f.dense["logits"])[0].numpy()
        x, y = f.keypoints.astype(int).T
        np.testing.assert_allclose(f.scores, heatmap[y, x], rtol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, rtol=1e-5)
        assert (f.dense["logits"] * 2).shape  # ordinary tensors outside inference mode

    def test_max_keypoints_and_nms(self, image, checkpoint):
        f = get_method("learned", checkpoint=checkpoint, threshold=0.0, max_keypoints=7)(image)
        assert len(f) == 7 and (np.diff(f.scores) <= 0).all()
        wide = get_method("learned", checkpoint=checkpoint, threshold=0.0, nms_radius=12)(image)
        assert len(wide) < len(get_method("learned", checkpoint=checkpoint, threshold=0.0)(image))

    def test_user_errors(self, image, checkpoint, tmp_path):
        with pytest.raises(UserError, match="multiples of 8"):
            get_method("learned", checkpoint=checkpoint)(image[:100])
        with pytest.raises(UserError, match="missing.pt"):
            get_method("learned", checkpoint=tmp_path / "missing.pt")
        with pytest.raises(UserError, match="threshold"):
            get_method("learned", checkpoint=checkpoint, threshold=-1)


@pytest.fixture(scope="module")
def xfeat():
    return get_method("xfeat")


class TestXFeat:
    def test_features(self, xfeat, image):
        f = xfeat(image)
        check_features(f, 64)
        assert 0 < len(f) <= 4096
        np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, atol=1e-5)
        assert (np.diff(f.scores) <= 0).all() and (f.scores > 0).all()  # strongest first
        np.testing.assert_array_equal(f.keypoints, np.rint(f.keypoints))  # pixel centres

    def test_top_k_and_threshold(self, xfeat, image):
        few = get_method("xfeat", top_k=50)(image)
        np.testing.assert_array_equal(few.keypoints, xfeat(image).keypoints[:50])
        strict = get_method("xfeat", detection_threshold=0.2)(image)
        assert len(strict) < len(xfeat(image))

    def test_sides_not_multiples_of_32_are_padded(self, xfeat, image):
        crop = image[:100, :150]
        f = get_method("xfeat", top_k=300)(crop)
        check_features(f, 64)
        assert len(f) == 300 and (f.keypoints[:, 0] <= 149).all()
        assert (f.keypoints[:, 1] <= 99).all()

    def test_blank_image_gives_no_features(self, xfeat):
        check_features(xfeat(np.zeros((H, W), np.float32)), 64)

    def test_settings_reject_unknown_options(self):
        with pytest.raises(UserError, match="xfeat.*nfeatures"):
            get_method("xfeat", nfeatures=10)
        with pytest.raises(UserError, match="xfeat.*top_k"):
            get_method("xfeat", top_k=0)

    def test_loads_the_packaged_weights_offline(self, monkeypatch, image):
        """The weights are the wheel's file; building and running touch no network."""
        import socket
        from importlib.resources import files

        from xspec.methods.xfeat import WEIGHTS

        weights = Path(str(files(WEIGHTS[0]).joinpath(WEIGHTS[1])))
        assert weights.is_file() and weights.stat().st_size > 1_000_000

        def no_network(*args, **kwargs):
            raise AssertionError("xfeat tried to reach the network")

        monkeypatch.setattr(socket.socket, "connect", no_network)
        monkeypatch.setattr(socket, "create_connection", no_network)
        monkeypatch.setattr(torch.hub, "download_url_to_file", no_network)
        monkeypatch.setattr(torch.hub, "load_state_dict_from_url", no_network)
        monkeypatch.setenv("HF_HUB_OFFLINE", "1")
        method = get_method("xfeat")
        state = torch.load(weights, map_location="cpu", weights_only=True)
        loaded = method.model.net.state_dict()
        assert all(torch.equal(loaded[k], v) for k, v in state.items())
        assert len(method(image)) > 0


class TestRegistry:
    def test_names(self):
        assert {"sift", "orb", "lghd", "superpoint", "learned", "xfeat"} <= set(METHODS.names())
        for name in ("sift", "orb", "lghd"):
            assert get_method(name).name == name

    def test_unknown_name_lists_known(self):
        with pytest.raises(UserError, match="surf.*learned, lghd, orb, sift, superpoint"):
            get_method("surf")

    def test_unknown_option(self):
        with pytest.raises(UserError, match="lghd.*nfeatures"):
            get_method("lghd", nfeatures=10)

    def test_option_of_wrong_type(self):
        with pytest.raises(UserError, match="learned.*threshold"):
            get_method("learned", checkpoint="x.pt", threshold="abc")

    def test_non_finite_option(self):
        with pytest.raises(UserError, match="sift.*sigma"):
            get_method("sift", sigma=float("nan"))
