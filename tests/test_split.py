from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from xspec.data.hdf5 import DatasetError
from xspec.data.split import build_split, read_split, split_keys, write_split
from xspec.params import DataParams, SplitParams


class TestSplitKeys:
    KEYS = [f"k{i:03d}" for i in range(50)]

    def test_disjoint_and_covering(self) -> None:
        train, val = split_keys(self.KEYS, 0.2, seed=0)
        assert not set(train) & set(val)
        assert sorted(train + val) == self.KEYS
        assert len(val) == 10

    def test_deterministic_by_seed(self) -> None:
        assert split_keys(self.KEYS, 0.2, 5) == split_keys(list(reversed(self.KEYS)), 0.2, 5)
        assert split_keys(self.KEYS, 0.2, 5) != split_keys(self.KEYS, 0.2, 6)

    def test_tiny_sets_keep_both_subsets(self) -> None:
        train, val = split_keys(["a", "b"], 0.01, 0)
        assert len(train) == 1 and len(val) == 1
        train, val = split_keys(["a", "b", "c"], 0.99, 0)
        assert len(train) == 1 and len(val) == 2

    def test_too_few(self) -> None:
        with pytest.raises(ValueError, match="at least 2"):
            split_keys(["a"], 0.2, 0)


def _data(train: tuple[Path, Path], test: tuple[Path, Path]) -> DataParams:
    return DataParams(
        source="multipoint",
        train_images=str(train[0]),
        train_labels=str(train[1]),
        test_images=str(test[0]),
        test_labels=str(test[1]),
    )


class TestBuildSplit:
    def test_manifest_round_trip(self, write_dataset, tmp_path: Path) -> None:
        data = _data(write_dataset("train", 10), write_dataset("test", 3, seed=1))
        split = build_split(data, SplitParams(seed=0, val_fraction=0.2))
        assert len(split.train.keys) == 8 and len(split.val.keys) == 2
        assert split.test.keys == ["test_000", "test_001", "test_002"]
        assert split.train.images == split.val.images == data.train_images
        write_split(split, tmp_path / "out" / "split.json")
        assert read_split(tmp_path / "out" / "split.json") == split

    def test_unlabelled_training_pair(self, write_dataset, tmp_path: Path) -> None:
        train = write_dataset("train", 4)
        other = write_dataset("other", 2, seed=2)
        data = _data((train[0], other[1]), write_dataset("test", 2))
        with pytest.raises(DatasetError, match=r"other_labels\.hdf5: no keypoints for 4"):
            build_split(data, SplitParams())

    def test_missing_real_file_is_named(self, write_dataset, tmp_path: Path) -> None:
        train = write_dataset("train", 4)
        data = _data(train, (tmp_path / "missing_test.hdf5", train[1]))
        with pytest.raises(DatasetError, match=r"missing_test\.hdf5: file not found"):
            build_split(data, SplitParams())

    def test_bad_pixels_in_any_pair_are_named_before_training(self, write_dataset) -> None:
        import h5py

        train = write_dataset("train", 6)
        with h5py.File(train[0], "r+") as f:  # the last pair, not one of the figure's examples
            f["train_005/thermal"][2, 3] = np.nan
        with pytest.raises(
            DatasetError, match=r"train\.hdf5: group 'train_005': thermal holds NaN"
        ):
            build_split(_data(train, write_dataset("test", 2)), SplitParams())

    def test_out_of_range_pixels_are_named(self, write_dataset) -> None:
        import h5py

        test = write_dataset("test", 3, seed=1)
        with h5py.File(test[0], "r+") as f:
            f["test_002/optical"][0, 0] = 1.5
        with pytest.raises(DatasetError, match=r"test\.hdf5: group 'test_002': optical values"):
            build_split(_data(write_dataset("train", 4), test), SplitParams())

    def test_keypoints_outside_the_image_are_named(self, write_dataset) -> None:
        import h5py

        train = write_dataset("train", 4)  # 16 x 24 images
        with h5py.File(train[1], "r+") as f:
            del f["train_003/keypoints"]
            f["train_003/keypoints"] = np.array([[3, 4], [16, 2]], np.int64)
        with pytest.raises(DatasetError, match=r"group 'train_003': keypoints reach .* 16 x 24"):
            build_split(_data(train, write_dataset("test", 2)), SplitParams())

    def test_train_file_as_test_file(self, write_dataset) -> None:
        train = write_dataset("train", 4)
        with pytest.raises(DatasetError, match="same file"):
            build_split(_data(train, train), SplitParams())

    @pytest.mark.parametrize("how", ["hardlink", "symlink", "copy"])
    def test_train_file_linked_or_copied_as_test_file(self, write_dataset, tmp_path, how) -> None:
        import os
        import shutil

        train = write_dataset("train", 4)
        test = tmp_path / "held_out.hdf5"
        {"hardlink": os.link, "symlink": os.symlink, "copy": shutil.copyfile}[how](train[0], test)
        with pytest.raises(DatasetError, match="held_out.hdf5.*same file .or the same content"):
            build_split(_data(train, (test, train[1])), SplitParams())

    def test_one_training_pair_is_named(self, write_dataset) -> None:
        data = _data(write_dataset("train", 1), write_dataset("test", 2, seed=1))
        with pytest.raises(DatasetError, match=r"train\.hdf5: holds 1 training pair.*at least 2"):
            build_split(data, SplitParams())

    def test_test_images_the_networks_cannot_take(self, write_dataset) -> None:
        train = write_dataset("train", 4, shape=(16, 24))
        test = write_dataset("test", 2, shape=(250, 318), seed=1)
        with pytest.raises(
            DatasetError, match=r"test\.hdf5: group 'test_000' is 250 x 318; .* multiples of 8"
        ):
            build_split(_data(train, test), SplitParams(), test_multiple=8)
        assert build_split(_data(train, test), SplitParams(), test_multiple=1).test.keys

    def test_training_images_smaller_than_the_crop(self, write_dataset) -> None:
        data = _data(write_dataset("train", 4, shape=(16, 24)), write_dataset("test", 2))
        with pytest.raises(DatasetError, match=r"'train_000' is 16 x 24; .* at least 16 x 32"):
            build_split(data, SplitParams(), crop=(16, 32))

    def test_study_params_require_multiples_of_8(self) -> None:
        from xspec.params import load_params

        from .conftest import ROOT

        assert load_params(ROOT / "params.yaml").test_side_multiple() == 8
