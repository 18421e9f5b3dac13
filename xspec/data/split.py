"""The train / validation / test split of the study, written once as a JSON manifest.

The training image file is split by seed into train and validation pairs (the paper: 80 % /
20 %); the test set is its own file (the paper splits train and test by flight). Every later
stage reads the manifest, so all of them see the same pairs.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from xspec.data.hdf5 import DatasetError, check_image_file, check_label_ranges, list_keys
from xspec.params import DataParams, SplitParams


@dataclass(frozen=True)
class Subset:
    """The pairs of one subset: an image file, its label file (or None) and the keys used."""

    images: str
    labels: str | None
    keys: list[str]


@dataclass(frozen=True)
class Split:
    source: str
    train: Subset
    val: Subset
    test: Subset


def split_keys(keys: list[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Split keys into (train, val) at random by seed; both sorted, disjoint, covering ``keys``.

    The validation subset gets ``round(val_fraction * len(keys))`` keys, at least one and leaving
    at least one for training.
    """
    if len(keys) < 2:
        raise ValueError(f"need at least 2 training pairs to split, got {len(keys)}")
    n_val = min(max(round(val_fraction * len(keys)), 1), len(keys) - 1)
    order = np.random.default_rng(seed).permutation(len(keys))
    ordered = sorted(keys)
    val = sorted(ordered[i] for i in order[:n_val])
    train = sorted(ordered[i] for i in order[n_val:])
    return train, val


def build_split(data: DataParams, params: SplitParams) -> Split:
    """Check the data files' layout and split the training pairs.

    Raises:
        DatasetError: a missing or malformed file, or training pairs without labels.
    """
    if Path(data.train_images).resolve() == Path(data.test_images).resolve():
        raise DatasetError(
            f"data.train_images and data.test_images are the same file {data.train_images!r}: "
            "the test pairs must be held out"
        )
    # Layout first (metadata only, cheap), then every value, before any training reads one.
    check_image_file(data.train_images)
    check_image_file(data.test_images)
    label_keys = set(list_keys(data.train_labels))
    train_sizes = check_image_file(data.train_images, read_values=True, progress=True)
    unlabelled = [k for k in train_sizes if k not in label_keys]
    if unlabelled:
        raise DatasetError(
            f"{data.train_labels}: no keypoints for {len(unlabelled)} training pairs of "
            f"{data.train_images}, e.g. group {unlabelled[0]!r}"
        )
    check_label_ranges(data.train_labels, train_sizes, progress=True)
    test_sizes = check_image_file(data.test_images, read_values=True, progress=True)
    if data.test_labels is not None:
        check_label_ranges(
            data.test_labels,
            {k: v for k, v in test_sizes.items() if k in set(list_keys(data.test_labels))},
        )
    train_keys, test_keys = list(train_sizes), list(test_sizes)
    train, val = split_keys(train_keys, params.val_fraction, params.seed)
    return Split(
        source=data.source,
        train=Subset(data.train_images, data.train_labels, train),
        val=Subset(data.train_images, data.train_labels, val),
        test=Subset(data.test_images, data.test_labels, test_keys),
    )


def write_split(split: Split, path: str | Path) -> None:
    """Write the manifest atomically (a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(asdict(split), indent=1) + "\n")
    os.replace(tmp, path)


def read_split(path: str | Path) -> Split:
    """Read a manifest written by :func:`write_split`."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: split manifest not found (run `dvc repro split`)")
    raw = json.loads(path.read_text())
    return Split(
        source=raw["source"],
        **{name: Subset(**raw[name]) for name in ("train", "val", "test")},
    )
