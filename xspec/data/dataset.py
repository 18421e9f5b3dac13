"""Training pairs for pretraining and fine-tuning: crop, spectrum swap, homography, photometry.

An item of :class:`TrainingPairs` is one aligned thermal-visible pair of the MultiPoint layout
turned into a (source, target) training pair: a random crop shared by both spectra, a random
choice of which spectrum is the (unwarped) source, the target warped by a random homography
``H`` (source pixels to target pixels), independent photometric augmentation of both, and the
keypoint labels of both images as 8x8-cell classes.

Every draw of an item comes from ``SeedSequence([seed, epoch, index])``, so an item depends on
nothing but (seed, epoch, index): not on DataLoader workers, their number or the order.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from xspec.data.augment import photometric_augment
from xspec.data.hdf5 import SPECTRA, DatasetError, list_keys, read_keypoints, read_pair
from xspec.data.homography import points_inside, sample_homography, warp_image
from xspec.geometry import transform_points_np
from xspec.params import AugmentParams

CELL = 8
DUSTBIN = CELL * CELL  # the "no keypoint" class of a cell


def round_pixels(points: np.ndarray) -> np.ndarray:
    """Nearest pixel of each point, ``floor(p + 0.5)`` (halves round up, unlike ``np.round``).

    Args:
        points: (N, 2) finite pixel coordinates (x, y).

    Returns:
        (N, 2) int64 pixel (x, y).
    """
    return np.floor(np.asarray(points, dtype=np.float64) + 0.5).astype(np.int64)


def cell_labels(
    points_xy: np.ndarray, shape: tuple[int, int], rng: np.random.Generator
) -> np.ndarray:
    """Detector labels: the class of each 8x8 cell, from keypoints.

    Each point is rounded to its nearest pixel; points outside the image are ignored. A cell's
    class is ``y_in_cell * 8 + x_in_cell`` of one of its keypoints (chosen uniformly at random
    among its distinct keypoint pixels if it has several), or 64 (the dustbin) if it has none.

    Args:
        points_xy: (N, 2) pixel coordinates (x, y).
        shape: image (H, W), both multiples of 8.
        rng: chooses among several keypoints of a cell.

    Returns:
        (H / 8, W / 8) int64 classes in [0, 64].
    """
    h, w = shape
    if h % CELL or w % CELL:
        raise ValueError(f"shape = {shape}: both sides must be multiples of {CELL}")
    labels = np.full((h // CELL, w // CELL), DUSTBIN, dtype=np.int64)
    points = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    points = points[points_inside(points, shape)]
    if len(points) == 0:
        return labels
    px, py = round_pixels(points).T
    pixels = np.unique(py * w + px)  # distinct keypoint pixels, so each is equally likely
    pixels = pixels[rng.permutation(len(pixels))]
    py, px = np.divmod(pixels, w)
    cells = (py // CELL) * (w // CELL) + px // CELL
    _, first = np.unique(cells, return_index=True)  # the first in random order: a random one
    labels.flat[cells[first]] = (py[first] % CELL) * CELL + px[first] % CELL
    return labels


class TrainingPairs(Dataset):
    """Random (source, target) training pairs from an image and a label file (MultiPoint layout).

    Files are opened per item (cheap next to decompressing the images), so the dataset holds
    no HDF5 handle and is safe to use from forked DataLoader workers.

    Items are dicts of tensors (h, w = ``config.crop``):

    - ``source``, ``target``: (1, h, w) float32 images in [0, 1]; the target is warped by H.
    - ``homography``: (3, 3) float64 H, source pixels (x, y) to target pixels.
    - ``source_valid``, ``target_valid``: (h, w) bool, target pixels that come from the source
      (the source is not warped: all True).
    - ``source_labels``, ``target_labels``: (h / 8, w / 8) int64 cell classes in [0, 64]
      (see :func:`cell_labels`): the source's keypoints in the crop, and their images under H
      that fall on valid target pixels.
    - ``source_spectrum``, ``target_spectrum``: () int64, 0 optical, 1 thermal.

    Call :meth:`set_epoch` before each epoch's DataLoader iterator is made, so that workers
    (which copy the dataset when the iterator starts) see it; with ``persistent_workers`` they
    would not.
    """

    def __init__(
        self,
        images: str | Path,
        labels: str | Path,
        keys: Sequence[str],
        config: AugmentParams,
        seed: int,
    ) -> None:
        if seed < 0:
            raise ValueError(f"seed = {seed}: expected >= 0")
        if len(keys) == 0:
            raise ValueError(f"{images}: no keys given")
        self.images, self.labels = Path(images), Path(labels)
        self.keys = list(keys)
        self.config = config
        self.seed = seed
        self.epoch = 0
        self._check_files()

    def _check_files(self) -> None:
        """Every key in both files, both spectra present and at least as large as the crop."""
        image_keys, label_keys = set(list_keys(self.images)), set(list_keys(self.labels))
        h, w = self.config.crop
        with h5py.File(self.images, "r") as f, h5py.File(self.labels, "r") as g:
            for key in self.keys:
                if key not in image_keys:
                    raise DatasetError(f"{self.images}: no group {key!r}")
                if key not in label_keys:
                    raise DatasetError(f"{self.labels}: no group {key!r}")
                if not isinstance(g[key], h5py.Group) or "keypoints" not in g[key]:
                    raise DatasetError(f"{self.labels}: group {key!r} has no 'keypoints' dataset")
                group = f[key]
                for name in SPECTRA:
                    if not isinstance(group, h5py.Group) or name not in group:
                        raise DatasetError(f"{self.images}: group {key!r} has no {name!r} dataset")
                    shape = group[name].shape
                    if len(shape) != 2 or shape[0] < h or shape[1] < w:
                        raise DatasetError(
                            f"{self.images}: group {key!r}: {name} has shape {shape}, smaller "
                            f"than the crop ({h}, {w})"
                        )

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose draws the items use."""
        if epoch < 0:
            raise ValueError(f"epoch = {epoch}: expected >= 0")
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < len(self.keys):
            raise IndexError(f"index {index} out of range for {len(self.keys)} pairs")
        key = self.keys[index]
        pair = read_pair(self.images, key)
        rows_cols = read_keypoints(self.labels, key)
        streams = np.random.SeedSequence([self.seed, self.epoch, index]).spawn(6)
        rng_crop, rng_swap, rng_h, rng_src, rng_tgt, rng_labels = (
            np.random.default_rng(s) for s in streams
        )
        return make_pair(
            pair.optical,
            pair.thermal,
            rows_cols[:, ::-1].astype(np.float64),
            self.config,
            (rng_crop, rng_swap, rng_h, rng_src, rng_tgt, rng_labels),
        )


def random_crop(
    shape: tuple[int, int], crop: tuple[int, int], rng: np.random.Generator
) -> tuple[int, int]:
    """Top-left (row, col) of a crop drawn uniformly among the positions inside ``shape``."""
    top = int(rng.integers(0, shape[0] - crop[0] + 1))
    left = int(rng.integers(0, shape[1] - crop[1] + 1))
    return top, left


def make_pair(
    optical: np.ndarray,
    thermal: np.ndarray,
    keypoints_xy: np.ndarray,
    config: AugmentParams,
    rngs: tuple[np.random.Generator, ...],
) -> dict[str, torch.Tensor]:
    """Turn one aligned pair into a training item (see :class:`TrainingPairs`).

    Args:
        optical: (H, W) float32 in [0, 1].
        thermal: (H, W) float32 in [0, 1], aligned with ``optical``.
        keypoints_xy: (N, 2) keypoint pixels (x, y) shared by both spectra.
        config: crop, homography and photometric parameters.
        rngs: six generators, for the crop, the swap, H, the source's and the target's
            photometry and the labels (separate streams, so that e.g. turning photometry off
            leaves the crops and homographies of an epoch unchanged).

    Returns:
        The item dict.
    """
    rng_crop, rng_swap, rng_h, rng_src, rng_tgt, rng_labels = rngs
    h, w = config.crop
    top, left = random_crop(optical.shape, config.crop, rng_crop)
    window = (slice(top, top + h), slice(left, left + w))
    images = (optical[window], thermal[window])
    points = np.asarray(keypoints_xy, dtype=np.float64).reshape(-1, 2) - [left, top]
    points = points[points_inside(points, (h, w))]

    swap = config.swap_spectra and bool(rng_swap.integers(2))
    src_spectrum, tgt_spectrum = (1, 0) if swap else (0, 1)

    H = sample_homography(rng_h, h, w, config.homography)
    target, target_valid = warp_image(images[tgt_spectrum], H, (h, w))
    source = photometric_augment(images[src_spectrum], rng_src, config.photometric)
    target = photometric_augment(target, rng_tgt, config.photometric)

    warped = transform_points_np(H, points)
    keep = points_inside(warped, (h, w))
    px, py = round_pixels(warped[keep]).T
    keep[keep] = target_valid[py, px]

    return {
        "source": torch.from_numpy(np.ascontiguousarray(source, dtype=np.float32))[None],
        "target": torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32))[None],
        "homography": torch.from_numpy(H),
        "source_valid": torch.from_numpy(np.ones((h, w), dtype=bool)),
        "target_valid": torch.from_numpy(target_valid),
        "source_labels": torch.from_numpy(cell_labels(points, (h, w), rng_labels)),
        "target_labels": torch.from_numpy(cell_labels(warped[keep], (h, w), rng_labels)),
        "source_spectrum": torch.tensor(src_spectrum, dtype=torch.int64),
        "target_spectrum": torch.tensor(tgt_spectrum, dtype=torch.int64),
    }
