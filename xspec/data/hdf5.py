"""Reading and writing the MultiPoint HDF5 layout.

Image file (``training.hdf5``, ``test.hdf5``): one top-level group per pair, named by the pair's
key, holding ``optical`` and ``thermal``: aligned 2-D arrays (H, W), floats in [0, 1] or uint8
(scaled by 1/255 on reading). A group may also hold ``thermal_raw`` and attributes (our synthetic
data stores its ``flight``).

Label file: groups with the same keys, each holding ``keypoints``: int64 (N, 2) of (row, col)
pixel positions shared by both spectra.

Every layout problem raises :class:`DatasetError` naming the file and the group.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from xspec.errors import UserError

SPECTRA = ("optical", "thermal")


class DatasetError(UserError):
    """An HDF5 file that does not follow the MultiPoint layout; names the file and group."""


@dataclass(frozen=True)
class ImagePair:
    """One aligned thermal-visible pair.

    Attributes:
        key: the group name in the image file.
        optical: (H, W) float32 in [0, 1].
        thermal: (H, W) float32 in [0, 1].
        attrs: the group's attributes (e.g. ``flight`` for synthetic data).
    """

    key: str
    optical: np.ndarray
    thermal: np.ndarray
    attrs: dict[str, object] = field(default_factory=dict)


@contextlib.contextmanager
def _open(path: str | Path, mode: str = "r") -> Iterator[h5py.File]:
    """The file, open; a missing, non-HDF5, truncated or damaged file (found on opening or on
    any read inside the block) is one DatasetError naming it."""
    path = Path(path)
    if mode == "r":
        if not path.is_file():
            raise DatasetError(f"{path}: file not found")
        if not h5py.is_hdf5(path):
            raise DatasetError(f"{path}: not an HDF5 file")
    try:
        with h5py.File(path, mode) as f:
            yield f
    except OSError as err:  # h5py's error for a truncated or corrupt file
        raise DatasetError(
            f"{path}: cannot read the HDF5 file (truncated or damaged?): {err}"
        ) from err


def _check_meta(data: np.ndarray | h5py.Dataset, path: Path, group: str, name: str) -> None:
    """Rank and dtype of one image, from an array or from HDF5 metadata alone."""
    if data.ndim != 2:
        raise DatasetError(
            f"{path}: group {group!r}: {name} has shape {data.shape}, expected (H, W)"
        )
    if data.dtype != np.uint8 and not np.issubdtype(data.dtype, np.floating):
        raise DatasetError(
            f"{path}: group {group!r}: {name} has dtype {data.dtype}, expected floats in [0, 1] "
            "or uint8"
        )


def _as_unit_float(data: np.ndarray, path: Path, group: str, name: str) -> np.ndarray:
    """One image as float32 in [0, 1] (uint8 scaled by 1/255), or a DatasetError."""
    _check_meta(data, path, group, name)
    if data.dtype == np.uint8:
        return data.astype(np.float32) / 255.0
    out = data.astype(np.float32, copy=False)
    if not np.isfinite(out).all():
        raise DatasetError(f"{path}: group {group!r}: {name} holds NaN or inf")
    lo, hi = float(out.min()), float(out.max())
    if lo < 0.0 or hi > 1.0:
        raise DatasetError(
            f"{path}: group {group!r}: {name} values lie in [{lo:.4g}, {hi:.4g}], expected [0, 1]"
        )
    return out


def _attrs(group: h5py.Group) -> dict[str, object]:
    return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in group.attrs.items()}


def _checked_pair(
    path: Path, key: str, optical: np.ndarray, thermal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Both spectra as float32 in [0, 1] with equal shapes, or a DatasetError."""
    optical = _as_unit_float(np.asarray(optical), path, key, "optical")
    thermal = _as_unit_float(np.asarray(thermal), path, key, "thermal")
    if optical.shape != thermal.shape:
        raise DatasetError(
            f"{path}: group {key!r}: optical {optical.shape} and thermal {thermal.shape} "
            "differ in shape"
        )
    return optical, thermal


def _read_group(f: h5py.File, path: Path, key: str) -> ImagePair:
    if key not in f:
        raise DatasetError(f"{path}: no group {key!r}")
    group = f[key]
    if not isinstance(group, h5py.Group):
        raise DatasetError(f"{path}: {key!r} is a dataset, expected a group holding {SPECTRA}")
    for name in SPECTRA:
        if name not in group:
            raise DatasetError(f"{path}: group {key!r} has no {name!r} dataset")
    optical, thermal = _checked_pair(path, key, group["optical"][()], group["thermal"][()])
    return ImagePair(key, optical, thermal, _attrs(group))


def list_keys(path: str | Path) -> list[str]:
    """The pair keys (top-level group names) of an image or label file, sorted."""
    with _open(path) as f:
        return sorted(f.keys())


def read_pair(path: str | Path, key: str) -> ImagePair:
    """Read and check one pair of an image file."""
    with _open(path) as f:
        return _read_group(f, Path(path), key)


def iter_pairs(path: str | Path, keys: Iterable[str] | None = None) -> Iterator[ImagePair]:
    """Yield the pairs of an image file (all, sorted by key, unless ``keys`` is given)."""
    path = Path(path)
    with _open(path) as f:
        for key in sorted(f.keys()) if keys is None else keys:
            yield _read_group(f, path, key)


def read_attrs(path: str | Path) -> dict[str, dict[str, object]]:
    """The attributes of every group, by key, without reading the images."""
    with _open(path) as f:
        return {k: _attrs(g) for k, g in f.items()}


def check_image_file(
    path: str | Path, read_values: bool = False, progress: bool = False
) -> dict[str, tuple[int, int]]:
    """Check every group of an image file; return each key's (H, W), keys sorted.

    Checks groups, the presence, rank, dtype and shapes of ``optical`` and ``thermal`` from the
    metadata alone, which is cheap even for the 36 GB real files; ``read_values`` also reads every
    image, one pair at a time, to check that its values are finite and in [0, 1] (``progress``:
    with a progress bar).
    """
    path = Path(path)
    with _open(path) as f:
        keys = sorted(f.keys())
        if not keys:
            raise DatasetError(f"{path}: holds no pair groups")
        sizes = {}
        bar = tqdm(keys, desc=f"check {path.name}", unit="pair", disable=not progress)
        for key in bar:
            group = f[key]
            if not isinstance(group, h5py.Group):
                raise DatasetError(
                    f"{path}: {key!r} is a dataset, expected a group holding {SPECTRA}"
                )
            shapes = []
            for name in SPECTRA:
                if name not in group:
                    raise DatasetError(f"{path}: group {key!r} has no {name!r} dataset")
                _check_meta(group[name], path, key, name)
                shapes.append(group[name].shape)
            if shapes[0] != shapes[1]:
                raise DatasetError(
                    f"{path}: group {key!r}: optical {shapes[0]} and thermal {shapes[1]} "
                    "differ in shape"
                )
            if read_values:
                _read_group(f, path, key)
            sizes[key] = shapes[0]
    return sizes


def check_label_ranges(
    path: str | Path, sizes: Mapping[str, tuple[int, int]], progress: bool = False
) -> None:
    """Every pair of ``sizes`` has keypoints in the label file ``path``, each inside its
    (H, W) image; a DatasetError names the file and the group otherwise."""
    path = Path(path)
    with _open(path) as f:
        for key in tqdm(sizes, desc=f"check {path.name}", unit="pair", disable=not progress):
            if key not in f or "keypoints" not in f[key]:
                raise DatasetError(f"{path}: group {key!r} has no 'keypoints' dataset")
            kp = _check_keypoints(f[key]["keypoints"][()], path, key)
            h, w = sizes[key]
            if kp.size and (kp[:, 0].max() >= h or kp[:, 1].max() >= w):
                raise DatasetError(
                    f"{path}: group {key!r}: keypoints reach (row, col) = "
                    f"({int(kp[:, 0].max())}, {int(kp[:, 1].max())}), outside its {h} x {w} image"
                )


def _check_keypoints(kp: np.ndarray, path: Path, key: str) -> np.ndarray:
    if kp.ndim != 2 or kp.shape[1] != 2:
        raise DatasetError(
            f"{path}: group {key!r}: keypoints have shape {kp.shape}, expected (N, 2) (row, col)"
        )
    if not np.issubdtype(kp.dtype, np.integer):
        raise DatasetError(
            f"{path}: group {key!r}: keypoints have dtype {kp.dtype}, expected int64"
        )
    if kp.size and kp.min() < 0:
        raise DatasetError(f"{path}: group {key!r}: keypoints hold negative positions")
    return kp.astype(np.int64, copy=False)


def read_keypoints(path: str | Path, key: str) -> np.ndarray:
    """Keypoints (N, 2) int64 (row, col) of one pair of a label file."""
    path = Path(path)
    with _open(path) as f:
        if key not in f:
            raise DatasetError(f"{path}: no group {key!r}")
        if "keypoints" not in f[key]:
            raise DatasetError(f"{path}: group {key!r} has no 'keypoints' dataset")
        return _check_keypoints(f[key]["keypoints"][()], path, key)


def read_labels(path: str | Path, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """All keypoints of a label file, by key."""
    path = Path(path)
    out = {}
    with _open(path) as f:
        for key in sorted(f.keys()) if keys is None else keys:
            if key not in f:
                raise DatasetError(f"{path}: no group {key!r}")
            if "keypoints" not in f[key]:
                raise DatasetError(f"{path}: group {key!r} has no 'keypoints' dataset")
            out[key] = _check_keypoints(f[key]["keypoints"][()], path, key)
    return out


# The file format PairWriter writes, pinned so that the bytes do not follow h5py's defaults: the
# oldest object formats that hold the data (readable by any HDF5 >= 1.8), never formats newer
# than HDF5 1.12's.
LIBVER = ("earliest", "v112")


def _create_file(path: Path) -> h5py.File:
    return h5py.File(path, "w", libver=LIBVER, track_order=False)


def _create_dataset(group: h5py.Group, name: str, data: np.ndarray) -> None:
    """Contiguous, unfiltered, no timestamps: bytes that depend on the data alone."""
    group.create_dataset(name, data=data, track_times=False, track_order=False)


class PairWriter:
    """Write an image file and its label file in the MultiPoint layout, pair by pair.

    The files' bytes depend on the pairs written and their order only, not on the time, the
    machine or the order of the attributes: images are float32, contiguous and uncompressed
    (gzip's output depends on the zlib the system's HDF5 loads, which differs between Linux
    distributions, so compressed files did not reproduce), datasets carry no timestamps, the
    format version is pinned (:data:`LIBVER`) and attributes are written sorted by name. A reader
    needs nothing but h5py.
    """

    def __init__(self, images: str | Path, labels: str | Path | None = None) -> None:
        self.images_path, self.labels_path = Path(images), None if labels is None else Path(labels)
        self.images_path.parent.mkdir(parents=True, exist_ok=True)
        self._images = _create_file(self.images_path)
        self._labels = None
        if self.labels_path is not None:
            self.labels_path.parent.mkdir(parents=True, exist_ok=True)
            self._labels = _create_file(self.labels_path)

    def write(
        self,
        key: str,
        optical: np.ndarray,
        thermal: np.ndarray,
        keypoints: np.ndarray | None = None,
        attrs: Mapping[str, object] | None = None,
    ) -> None:
        """Add one pair: optical/thermal (H, W) in [0, 1], keypoints (N, 2) int64 (row, col)."""
        path = self.images_path
        if key in self._images:
            raise DatasetError(f"{path}: group {key!r} written twice")
        images = _checked_pair(path, key, optical, thermal)
        group = self._images.create_group(key, track_order=False)
        for name, img in zip(SPECTRA, images, strict=True):
            _create_dataset(group, name, img)
        for k in sorted(attrs or {}):
            group.attrs[k] = attrs[k]
        if self._labels is not None:
            if keypoints is None:
                raise DatasetError(f"{self.labels_path}: group {key!r}: keypoints missing")
            kp = _check_keypoints(np.asarray(keypoints), self.labels_path, key)
            _create_dataset(self._labels.create_group(key, track_order=False), "keypoints", kp)

    def close(self) -> None:
        self._images.close()
        if self._labels is not None:
            self._labels.close()

    def __enter__(self) -> PairWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
