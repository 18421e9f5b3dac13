from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from xspec.data.hdf5 import PairWriter

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def write_dataset(tmp_path: Path):
    """Write a small image + label file in the MultiPoint layout; returns their paths."""

    def write(name: str, n: int, shape: tuple[int, int] = (16, 24), seed: int = 0):
        rng = np.random.default_rng(seed)
        images, labels = tmp_path / f"{name}.hdf5", tmp_path / f"{name}_labels.hdf5"
        with PairWriter(images, labels) as w:
            for i in range(n):
                kp = rng.integers(0, min(shape), size=(5, 2), dtype=np.int64)
                w.write(f"{name}_{i:03d}", rng.random(shape), rng.random(shape), kp)
        return images, labels

    return write
