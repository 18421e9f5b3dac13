from __future__ import annotations

import hashlib
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from xspec.data.hdf5 import (
    DatasetError,
    PairWriter,
    check_image_file,
    iter_pairs,
    list_keys,
    read_attrs,
    read_keypoints,
    read_labels,
    read_pair,
)


def _raw_file(path: Path, groups: dict[str, dict[str, np.ndarray]]) -> Path:
    """An HDF5 file written with h5py directly, bypassing our writer's checks."""
    with h5py.File(path, "w") as f:
        for key, datasets in groups.items():
            g = f.create_group(key)
            for name, data in datasets.items():
                g.create_dataset(name, data=data)
    return path


def _good(shape=(8, 10)) -> dict[str, np.ndarray]:
    return {"optical": np.full(shape, 0.5), "thermal": np.zeros(shape)}


class TestRoundTrip:
    def test_images_labels_and_attrs(self, tmp_path: Path) -> None:
        rng = np.random.default_rng(0)
        opt, th = rng.random((12, 16)).astype(np.float32), rng.random((12, 16)).astype(np.float32)
        kp = np.array([[1, 2], [11, 15]], dtype=np.int64)
        with PairWriter(tmp_path / "i.hdf5", tmp_path / "l.hdf5") as w:
            w.write("b", opt, th, kp, {"flight": "f1"})
            w.write("a", th, opt, kp[:1])
        assert list_keys(tmp_path / "i.hdf5") == ["a", "b"]
        pair = read_pair(tmp_path / "i.hdf5", "b")
        np.testing.assert_array_equal(pair.optical, opt)
        np.testing.assert_array_equal(pair.thermal, th)
        assert pair.attrs == {"flight": "f1"}
        got = read_keypoints(tmp_path / "l.hdf5", "b")
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, kp)
        assert [p.key for p in iter_pairs(tmp_path / "i.hdf5")] == ["a", "b"]
        assert read_attrs(tmp_path / "i.hdf5")["b"] == {"flight": "f1"}
        assert set(read_labels(tmp_path / "l.hdf5")) == {"a", "b"}
        assert check_image_file(tmp_path / "i.hdf5", read_values=True) == {
            "a": (12, 16),
            "b": (12, 16),
        }

    def test_writer_bytes_depend_on_the_data_only(self, tmp_path: Path) -> None:
        """Issue 14: the same pairs give the same bytes, written a second later (HDF5 would store
        timestamps) and with the attributes given in another order."""
        rng = np.random.default_rng(1)
        images = [rng.random((2, 20, 24)).astype(np.float32) for _ in range(3)]
        keypoints = [np.array([[1, 2], [3, 4]]), np.zeros((0, 2), np.int64), np.array([[5, 6]])]

        def write(name: str, attrs: dict) -> list[str]:
            paths = tmp_path / f"{name}.hdf5", tmp_path / f"{name}_labels.hdf5"
            with PairWriter(*paths) as w:
                for i, (img, kp) in enumerate(zip(images, keypoints, strict=True)):
                    w.write(f"f_{i:05d}", img[0], img[1], kp, attrs)
            return [hashlib.md5(p.read_bytes()).hexdigest() for p in paths]

        first = write("a", {"flight": "f01", "hour": 8.5})
        time.sleep(1.1)  # HDF5's timestamps have a resolution of one second
        assert write("b", {"flight": "f01", "hour": 8.5}) == first
        assert write("c", {"hour": 8.5, "flight": "f01"}) == first
        with h5py.File(tmp_path / "a.hdf5") as f:
            data = f["f_00001"]["optical"]
            assert data.compression is None and data.chunks is None and not data.shuffle
            assert list(f["f_00001"].attrs) == ["flight", "hour"]

    def test_uint8_is_scaled(self, tmp_path: Path) -> None:
        img = np.array([[0, 255], [51, 102]], dtype=np.uint8)
        path = _raw_file(tmp_path / "u8.hdf5", {"k": {"optical": img, "thermal": img}})
        pair = read_pair(path, "k")
        assert pair.optical.dtype == np.float32
        np.testing.assert_allclose(pair.optical, [[0, 1], [0.2, 0.4]], atol=1e-7)

    def test_float64_read_as_float32(self, tmp_path: Path) -> None:
        path = _raw_file(tmp_path / "f.hdf5", {"k": _good()})
        assert read_pair(path, "k").thermal.dtype == np.float32


class TestErrors:
    def test_missing_file(self, tmp_path: Path) -> None:
        with pytest.raises(DatasetError, match=r"nope\.hdf5: file not found"):
            read_pair(tmp_path / "nope.hdf5", "k")

    def test_not_hdf5(self, tmp_path: Path) -> None:
        path = tmp_path / "text.hdf5"
        path.write_text("hello")
        with pytest.raises(DatasetError, match=r"text\.hdf5: not an HDF5 file"):
            check_image_file(path)

    @pytest.mark.parametrize("missing", ["optical", "thermal"])
    def test_group_without_spectrum(self, tmp_path: Path, missing: str) -> None:
        datasets = _good()
        del datasets[missing]
        path = _raw_file(tmp_path / "m.hdf5", {"pair7": datasets})
        for call in (lambda: read_pair(path, "pair7"), lambda: check_image_file(path)):
            with pytest.raises(DatasetError, match=f"m.hdf5: group 'pair7' has no '{missing}'"):
                call()

    def test_shapes_differ(self, tmp_path: Path) -> None:
        groups = {"p": {"optical": np.zeros((8, 10)), "thermal": np.zeros((8, 12))}}
        path = _raw_file(tmp_path / "s.hdf5", groups)
        for call in (lambda: read_pair(path, "p"), lambda: check_image_file(path)):
            with pytest.raises(DatasetError, match=r"s\.hdf5: group 'p'.*differ in shape"):
                call()

    @pytest.mark.parametrize("bad", [1.5, -0.1, np.nan])
    def test_values_out_of_range(self, tmp_path: Path, bad: float) -> None:
        groups = {"ok": _good(), "hot": _good()}
        groups["hot"]["thermal"][3, 4] = bad
        path = _raw_file(tmp_path / "r.hdf5", groups)
        read_pair(path, "ok")
        with pytest.raises(DatasetError, match=r"r\.hdf5: group 'hot': thermal"):
            read_pair(path, "hot")
        with pytest.raises(DatasetError, match="'hot'"):
            check_image_file(path, read_values=True)

    def test_wrong_rank_and_dtype(self, tmp_path: Path) -> None:
        groups = {
            "rgb": {"optical": np.zeros((4, 4, 3)), "thermal": np.zeros((4, 4))},
            "txt": {"optical": np.zeros((4, 4), dtype=np.int32), "thermal": np.zeros((4, 4))},
        }
        path = _raw_file(tmp_path / "d.hdf5", groups)
        with pytest.raises(DatasetError, match=r"group 'rgb': optical has shape \(4, 4, 3\)"):
            read_pair(path, "rgb")
        with pytest.raises(DatasetError, match="group 'txt': optical has dtype int32"):
            read_pair(path, "txt")

    def test_missing_group(self, tmp_path: Path) -> None:
        path = _raw_file(tmp_path / "g.hdf5", {"a": _good()})
        with pytest.raises(DatasetError, match="g.hdf5: no group 'b'"):
            read_pair(path, "b")

    def test_empty_file(self, tmp_path: Path) -> None:
        path = _raw_file(tmp_path / "e.hdf5", {})
        with pytest.raises(DatasetError, match="no pair groups"):
            check_image_file(path)

    def test_bad_keypoints(self, tmp_path: Path) -> None:
        groups = {
            "flat": {"keypoints": np.arange(6, dtype=np.int64)},
            "float": {"keypoints": np.zeros((3, 2), dtype=np.float32)},
            "empty": {},
        }
        path = _raw_file(tmp_path / "l.hdf5", groups)
        with pytest.raises(DatasetError, match=r"group 'flat': keypoints have shape \(6,\)"):
            read_keypoints(path, "flat")
        with pytest.raises(DatasetError, match="group 'float': keypoints have dtype float32"):
            read_keypoints(path, "float")
        with pytest.raises(DatasetError, match="group 'empty' has no 'keypoints'"):
            read_labels(path, ["empty"])

    def test_writer_rejects_bad_pairs(self, tmp_path: Path) -> None:
        with PairWriter(tmp_path / "w.hdf5") as w:
            with pytest.raises(DatasetError, match="group 'x'.*values lie in"):
                w.write("x", np.full((4, 4), 2.0), np.zeros((4, 4)))
            w.write("y", np.zeros((4, 4)), np.zeros((4, 4)))
            with pytest.raises(DatasetError, match="'y' written twice"):
                w.write("y", np.zeros((4, 4)), np.zeros((4, 4)))


def test_truncated_file_is_one_error_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "t.hdf5"
    with PairWriter(path) as w:
        for i in range(3):
            w.write(f"p{i}", np.full((64, 80), 0.5), np.full((64, 80), 0.25))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    for call in (lambda: check_image_file(path, read_values=True), lambda: read_pair(path, "p2")):
        with pytest.raises(DatasetError, match=r"t\.hdf5: (cannot read the HDF5 file|not an HDF5)"):
            call()
