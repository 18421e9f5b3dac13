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

from xspec.atomic import write_text
from xspec.data.hdf5 import DatasetError, check_image_file, check_label_ranges, list_keys
from xspec.digest import file_digest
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


def build_split(
    data: DataParams,
    params: SplitParams,
    crop: tuple[int, int] = (1, 1),
    test_multiple: int = 1,
) -> Split:
    """Check the data files' layout and split the training pairs.

    Args:
        crop: (H, W) every training image must reach (``augment.crop``).
        test_multiple: what every test image side must be a multiple of (the learned
            networks' stride and the weighted pipeline's window: ``Params.test_side_multiple``).
    Raises:
        DatasetError: a missing or malformed file, training pairs without labels, fewer than
            two training pairs, images of a size the study cannot use, or a test file that is
            the training file (by path, link or content).
    """
    # Layout first (metadata only, cheap), then every value, before any training reads one.
    check_image_file(data.train_images)
    check_image_file(data.test_images)
    _check_held_out(data.train_images, data.test_images)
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
    _check_sizes(data.train_images, train_sizes, "at least", crop)
    _check_sizes(data.test_images, test_sizes, "multiples of", (test_multiple, test_multiple))
    train_keys, test_keys = list(train_sizes), list(test_sizes)
    if len(train_keys) < 2:
        raise DatasetError(
            f"{data.train_images}: holds {len(train_keys)} training pair; the split needs at "
            "least 2 (one to train on, one to validate on)"
        )
    train, val = split_keys(train_keys, params.val_fraction, params.seed)
    return Split(
        source=data.source,
        train=Subset(data.train_images, data.train_labels, train),
        val=Subset(data.train_images, data.train_labels, val),
        test=Subset(data.test_images, data.test_labels, test_keys),
    )


def _check_held_out(train: str, test: str) -> None:
    """The test file is not the training file: not by path, hard or soft link, or content."""
    same = os.path.samefile(train, test)
    if not same and os.path.getsize(train) == os.path.getsize(test):
        same = file_digest(train) == file_digest(test)
    if same:
        raise DatasetError(
            f"data.train_images {train!r} and data.test_images {test!r} are the same file (or "
            "the same content): the test pairs must be held out"
        )


def _check_sizes(
    path: str, sizes: dict[str, tuple[int, int]], rule: str, bound: tuple[int, int]
) -> None:
    """Every pair's (H, W) is "at least" ``bound`` or "multiples of" it; the first that is
    not is named with its group."""
    for key, (h, w) in sizes.items():
        bad = (
            (h < bound[0] or w < bound[1]) if rule == "at least" else (h % bound[0] or w % bound[1])
        )
        if bad:
            why = (
                "augment.crop"
                if rule == "at least"
                else "the networks' stride 8 and evaluate.weighted.window"
            )
            raise DatasetError(
                f"{path}: group {key!r} is {h} x {w}; its sides must be {rule} "
                f"{bound[0]} x {bound[1]} ({why})"
            )


def write_split(split: Split, path: str | Path) -> None:
    """Write the manifest atomically (a reader never sees half a file; a full disk keeps the
    earlier one and says so in one line)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(asdict(split), indent=1) + "\n")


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
