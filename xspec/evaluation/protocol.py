"""The test protocol: every test pair with one seeded ground-truth homography.

Each test pair gets one random homography (the same for every method, fixed by
``evaluate.seed`` and the pair's position), applied to the pair's image that is not the source
spectrum, at full size (512x640 for the MultiPoint data), without photometric augmentation.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xspec.data.hdf5 import ImagePair, iter_pairs, read_pair
from xspec.data.homography import sample_homography, warp_pixels
from xspec.data.split import Subset
from xspec.params import EvaluateParams


@dataclass(frozen=True)
class ProtocolPair:
    """One test pair as every method sees it.

    Attributes:
        key, flight: the pair's HDF5 group and flight.
        source: (H, W) float32 in [0, 1], the source-spectrum image (never warped).
        other: (H, W) float32, the other spectrum before warping (the "rectified" image).
        target: (H, W) float32, ``other`` warped by ``homography``.
        homography: (3, 3) float64 ground truth, source -> target pixels.
    """

    key: str
    flight: str
    source: np.ndarray
    other: np.ndarray
    target: np.ndarray
    homography: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) of the source image."""
        return self.source.shape


def warped_pair(pair: ImagePair, homography: np.ndarray, source_spectrum: str) -> ProtocolPair:
    """``pair`` with its non-source image warped by the (3, 3) ``homography``."""
    if source_spectrum == "thermal":
        source, other = pair.thermal, pair.optical
    else:
        source, other = pair.optical, pair.thermal
    target = warp_pixels(other, homography, other.shape)
    flight = str(pair.attrs.get("flight", ""))
    return ProtocolPair(pair.key, flight, source, other, target.astype(np.float32), homography)


def protocol_keys(subset: Subset, params: EvaluateParams) -> list[str]:
    """The evaluated test pairs in key order (the first ``max_pairs``)."""
    return list(subset.keys[: params.max_pairs] if params.max_pairs else subset.keys)


def pair_homography(index: int, size: tuple[int, int], params: EvaluateParams) -> np.ndarray:
    """The ground truth of the ``index``-th test pair: (3, 3) float64, seeded by (seed, index)."""
    rng = np.random.default_rng(np.random.SeedSequence([params.seed, index]))
    return sample_homography(rng, size[0], size[1], params.homography)


def protocol_pairs(subset: Subset, params: EvaluateParams) -> Iterator[ProtocolPair]:
    """The test pairs in key order, each warped by its own seeded homography."""
    keys = protocol_keys(subset, params)
    for index, pair in enumerate(iter_pairs(subset.images, keys)):
        homography = pair_homography(index, pair.optical.shape, params)
        yield warped_pair(pair, homography, params.source_spectrum)


def read_protocol_pair(
    images: str | Path, key: str, homography: np.ndarray, source_spectrum: str
) -> ProtocolPair:
    """Test pair ``key`` of ``images`` warped by its stored ground truth ``homography``."""
    return warped_pair(read_pair(images, key), homography, source_spectrum)
