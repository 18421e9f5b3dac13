from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from xspec.data.hdf5 import PairWriter
from xspec.data.split import Split, build_split, write_split
from xspec.params import DataParams, load_params, read_yaml

ROOT = Path(__file__).resolve().parents[1]


def tiny_params(**sections: dict) -> dict:
    """tests/params.tiny.yaml as a dict, with some sections updated (one level deep)."""
    raw = read_yaml(ROOT / "tests/params.tiny.yaml")
    for name, values in sections.items():
        raw[name] = {**raw.get(name, {}), **values}
    return raw


@pytest.fixture(scope="session")
def small_study(tmp_path_factory) -> dict[str, Path]:
    """Rendered synthetic pairs (96x128) in the MultiPoint layout, their split manifest, and a
    matching params file (`data.source: multipoint` pointing at them, small crops)."""
    from xspec.data.synthetic import FlightConditions, iter_flight

    root = tmp_path_factory.mktemp("study")
    paths = {}
    for split, hour, n in (("train", 11.0, 6), ("test", 21.0, 2)):
        flight = FlightConditions(f"{split}flight", hour, split, n)
        images, labels = root / f"{split}.hdf5", root / f"{split}_labels.hdf5"
        with PairWriter(images, labels) as w:
            for key, pair in iter_flight(7, flight, 96, 128):
                w.write(key, pair.optical, pair.thermal, pair.keypoints, {"flight": flight.name})
        paths[split] = (images, labels)
    data = {
        "source": "multipoint",
        "train_images": str(paths["train"][0]),
        "train_labels": str(paths["train"][1]),
        "test_images": str(paths["test"][0]),
        "test_labels": str(paths["test"][1]),
    }
    raw = tiny_params(data=data, augment={"crop": [64, 96]})
    params_path = root / "params.yaml"
    params_path.write_text(yaml.safe_dump(raw))
    params = load_params(params_path)
    split: Split = build_split(DataParams(**data), params.split)
    write_split(split, root / "split.json")
    return {"root": root, "params": params_path, "split": root / "split.json"}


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


@pytest.fixture
def full_disk(tmp_path: Path):
    """A real, tiny tmpfs (64 KiB) mounted in ``tmp_path / "disk"``: writes past its size fail
    with ENOSPC, as on a full disk. Skipped where this process may not mount (not root)."""
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def fill_disk(disk: Path, leave: int = 4096) -> Path:
    """Fill the tmpfs ``disk`` up to ``leave`` free bytes with a file ``filler``."""
    import os

    stat = os.statvfs(disk)
    filler = disk / "filler"
    filler.write_bytes(b"\0" * max(stat.f_bavail * stat.f_frsize - leave, 0))
    return filler
