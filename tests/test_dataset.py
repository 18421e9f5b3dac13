from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from xspec.data.dataset import DUSTBIN, TrainingPairs, cell_labels
from xspec.data.hdf5 import DatasetError, PairWriter, read_pair
from xspec.data.homography import warp_image
from xspec.geometry import transform_points_np
from xspec.params import AugmentParams, PhotometricParams

SHAPE = (64, 80)
CROP = (32, 48)


def smooth(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A textured image with no two equal windows (so a crop can be located in it)."""
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    base = 0.5 + 0.2 * np.sin(xs / 3.0 + rng.uniform(0, 6)) * np.cos(ys / 4.0 + rng.uniform(0, 6))
    return np.clip(base + 0.2 * rng.random(shape), 0, 1)


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path, list[str]]:
    """Six pairs; keypoints on a 16 px grid (at most one per 8x8 cell) plus jitter."""
    rng = np.random.default_rng(0)
    images, labels = tmp_path / "pairs.hdf5", tmp_path / "labels.hdf5"
    keys = [f"pair_{i}" for i in range(6)]
    with PairWriter(images, labels) as w:
        for key in keys:
            rows, cols = np.mgrid[2 : SHAPE[0] : 16, 3 : SHAPE[1] : 16]
            kp = np.stack([rows.ravel(), cols.ravel()], 1) + rng.integers(0, 5, (rows.size, 2))
            w.write(key, smooth(rng, SHAPE), smooth(rng, SHAPE), kp.astype(np.int64))
    return images, labels, keys


def decode(labels: np.ndarray) -> np.ndarray:
    """(x, y) pixels of the non-dustbin cells of a label map."""
    cy, cx = np.nonzero(labels != DUSTBIN)
    lab = labels[cy, cx]
    return np.stack([cx * 8 + lab % 8, cy * 8 + lab // 8], 1)


class TestCellLabels:
    def test_empty_is_dustbin(self):
        out = cell_labels(np.zeros((0, 2)), (16, 24), np.random.default_rng(0))
        assert out.shape == (2, 3) and out.dtype == np.int64 and (out == DUSTBIN).all()

    def test_one_point_per_cell(self):
        pts = np.array([[10.0, 3.0], [1.0, 0.0], [0.0, 9.0], [23.0, 15.0]])
        out = cell_labels(pts, (16, 24), np.random.default_rng(0))
        expected = np.full((2, 3), DUSTBIN)
        expected[0, 1] = 3 * 8 + 2  # x 10 -> cell 1, x_in 2; y 3
        expected[0, 0] = 1  # y * 8 + x
        expected[1, 0] = 8  # (0, 9): y_in 1
        expected[1, 2] = 63
        np.testing.assert_array_equal(out, expected)

    def test_rounds_subpixel_and_ignores_outside(self):
        pts = np.array([[2.5, 3.49], [-0.6, 0.0], [24.0, 2.0], [np.inf, 1.0]])
        out = cell_labels(pts, (16, 24), np.random.default_rng(0))
        assert out[0, 0] == 3 * 8 + 3 and (out.ravel()[1:] == DUSTBIN).all()

    def test_two_points_in_a_cell_gives_one_of_them(self):
        pts = np.array([[1.0, 1.0], [6.0, 5.0]])
        seen = {int(cell_labels(pts, (8, 8), np.random.default_rng(s))[0, 0]) for s in range(30)}
        assert seen == {9, 46}

    def test_deterministic(self):
        pts = np.random.default_rng(0).uniform(0, 32, (50, 2))
        a = cell_labels(pts, (32, 32), np.random.default_rng(1))
        b = cell_labels(pts, (32, 32), np.random.default_rng(1))
        np.testing.assert_array_equal(a, b)

    def test_shape_not_multiple_of_8(self):
        with pytest.raises(ValueError, match="multiples of 8"):
            cell_labels(np.zeros((0, 2)), (12, 16), np.random.default_rng(0))


class TestTrainingPairs:
    def test_item_shapes_and_dtypes(self, files):
        images, labels, keys = files
        item = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP), seed=0)[0]
        h, w = CROP
        expected = {
            "source": ((1, h, w), torch.float32),
            "target": ((1, h, w), torch.float32),
            "homography": ((3, 3), torch.float64),
            "source_valid": ((h, w), torch.bool),
            "target_valid": ((h, w), torch.bool),
            "source_labels": ((h // 8, w // 8), torch.int64),
            "target_labels": ((h // 8, w // 8), torch.int64),
            "source_spectrum": ((), torch.int64),
            "target_spectrum": ((), torch.int64),
        }
        assert {k: (tuple(v.shape), v.dtype) for k, v in item.items()} == expected
        assert item["source_valid"].all()
        for name in ("source", "target"):
            assert 0 <= item[name].min() and item[name].max() <= 1
        for name in ("source_labels", "target_labels"):
            assert 0 <= item[name].min() and item[name].max() <= DUSTBIN
        assert {int(item["source_spectrum"]), int(item["target_spectrum"])} == {0, 1}

    def test_deterministic_per_seed_epoch_index(self, files):
        images, labels, keys = files
        a = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP), seed=3)
        b = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP), seed=3)
        for k, v in a[2].items():
            assert torch.equal(v, b[2][k]), k
        a.set_epoch(1)
        assert not torch.equal(a[2]["homography"], b[2]["homography"])
        b.set_epoch(1)
        assert torch.equal(a[2]["target"], b[2]["target"])
        other_seed = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP), seed=4)
        assert not torch.equal(a[2]["homography"], other_seed[2]["homography"])

    def test_images_are_crop_and_warped_crop(self, files):
        images, labels, keys = files
        cfg = AugmentParams(crop=CROP, photometric=PhotometricParams(enabled=False))
        ds = TrainingPairs(images, labels, keys, cfg, seed=0)
        h, w = CROP
        for index in range(len(ds)):
            item = ds[index]
            pair = read_pair(images, keys[index])
            spectra = (pair.optical, pair.thermal)
            src = spectra[int(item["source_spectrum"])]
            tgt = spectra[int(item["target_spectrum"])]
            source = item["source"][0].numpy()
            offsets = [
                (t, left)
                for t in range(SHAPE[0] - h + 1)
                for left in range(SHAPE[1] - w + 1)
                if np.array_equal(src[t : t + h, left : left + w], source)
            ]
            assert len(offsets) == 1
            t, left = offsets[0]
            H = item["homography"].numpy()
            expected, valid = warp_image(tgt[t : t + h, left : left + w], H, (h, w))
            np.testing.assert_allclose(item["target"][0].numpy(), expected, atol=1e-6)
            np.testing.assert_array_equal(item["target_valid"].numpy(), valid)

    def test_target_labels_consistent_with_h(self, files):
        images, labels, keys = files
        ds = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP), seed=1)
        n_target = 0
        for epoch in range(3):
            ds.set_epoch(epoch)
            for index in range(len(ds)):
                item = ds[index]
                H = item["homography"].numpy()
                # The grid puts at most one keypoint in a cell: the source labels are all of them.
                source = decode(item["source_labels"].numpy()).astype(np.float64)
                target = decode(item["target_labels"].numpy())
                warped = transform_points_np(H, source)
                rounded = np.floor(warped + 0.5)
                valid = item["target_valid"].numpy()
                for p in target:
                    assert (np.abs(rounded - p).max(axis=1) == 0).any()
                    assert valid[p[1], p[0]]
                # Conversely, every source keypoint landing on a valid pixel labels its cell.
                h, w = CROP
                inside = (rounded >= 0).all(1) & (rounded[:, 0] < w) & (rounded[:, 1] < h)
                for x, y in rounded[inside].astype(int):
                    if valid[y, x]:
                        assert item["target_labels"][y // 8, x // 8] != DUSTBIN
                n_target += len(target)
        assert n_target > 0

    def test_swap_spectra(self, files):
        images, labels, keys = files
        swapped = set()
        for swap in (True, False):
            ds = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP, swap_spectra=swap), 0)
            for epoch in range(4):
                ds.set_epoch(epoch)
                for index in range(len(ds)):
                    pair = (int(ds[index]["source_spectrum"]), int(ds[index]["target_spectrum"]))
                    if not swap:
                        assert pair == (0, 1)
                    else:
                        swapped.add(pair)
        assert swapped == {(0, 1), (1, 0)}

    def test_crop_larger_than_image(self, files):
        images, labels, keys = files
        with pytest.raises(DatasetError, match=r"pairs\.hdf5.*\(64, 80\).*\(72, 48\)"):
            TrainingPairs(images, labels, keys, AugmentParams(crop=(72, 48)), seed=0)

    def test_missing_keys(self, files, tmp_path):
        images, labels, keys = files
        with pytest.raises(DatasetError, match=r"pairs\.hdf5: no group 'nope'"):
            TrainingPairs(images, labels, [*keys, "nope"], AugmentParams(crop=CROP), seed=0)
        other = tmp_path / "other_labels.hdf5"
        with PairWriter(tmp_path / "other.hdf5", other) as w:
            w.write(keys[0], np.zeros(SHAPE), np.zeros(SHAPE), np.zeros((0, 2), np.int64))
        with pytest.raises(DatasetError, match=rf"other_labels\.hdf5: no group '{keys[1]}'"):
            TrainingPairs(images, other, keys, AugmentParams(crop=CROP), seed=0)

    def test_bad_crop(self):
        with pytest.raises(ValueError, match="multiples of 8"):
            AugmentParams(crop=(30, 48))

    def test_dataloader_collates_and_workers_agree(self, files):
        images, labels, keys = files
        ds = TrainingPairs(images, labels, keys, AugmentParams(crop=CROP), seed=5)
        ds.set_epoch(2)
        serial = list(DataLoader(ds, batch_size=2, num_workers=0))
        parallel = list(DataLoader(ds, batch_size=2, num_workers=2))
        assert len(serial) == len(parallel) == 3
        batch = serial[0]
        assert batch["source"].shape == (2, 1, *CROP)
        assert batch["homography"].shape == (2, 3, 3)
        assert batch["source_labels"].shape == (2, CROP[0] // 8, CROP[1] // 8)
        assert batch["target_spectrum"].shape == (2,)
        for a, b in zip(serial, parallel, strict=True):
            for k in a:
                assert torch.equal(a[k], b[k]), k
