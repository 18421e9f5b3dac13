"""Writing the embedded synthetic dataset to disk in the MultiPoint layout."""

from __future__ import annotations

import multiprocessing
import os
import shutil
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm

from xspec.data.hdf5 import PairWriter
from xspec.data.synthetic import FlightConditions, RenderedPair, pair_seed, render_pair
from xspec.params import SYNTHETIC_FILES, FlightParams, SynthesizeParams

# The file names inside the output folder, as `data.*` expects them.
FILE_NAMES = {key: Path(path).name for key, path in SYNTHETIC_FILES.items()}


def flights_from_params(params: SynthesizeParams) -> list[FlightConditions]:
    return _conditions(params.flights)


def _conditions(flights: Sequence[FlightParams]) -> list[FlightConditions]:
    return [FlightConditions(**f.model_dump()) for f in flights]


def _pool_context() -> multiprocessing.context.BaseContext:
    """Worker processes that start from a fresh interpreter: a fork of a process whose OpenCV,
    OpenBLAS, DuckDB or torch threads hold a lock can deadlock in the child."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _render(job: tuple[int, FlightConditions, int, int, int]) -> RenderedPair:
    seed, flight, index, height, width = job
    return render_pair(pair_seed(seed, flight.name, index), flight, height, width)


def _jobs(
    seed: int, height: int, width: int, flights: Sequence[FlightParams], split: str
) -> Iterator[tuple[str, str, tuple]]:
    for flight in _conditions(flights):
        if flight.split != split:
            continue
        for i in range(flight.pairs):
            key = f"{flight.name}_{i:05d}"
            yield key, flight.name, (seed, flight, i, height, width)


def generate_dataset(params: SynthesizeParams, out_dir: str | Path, workers: int = 0) -> dict:
    """Render every flight and write the four files of the MultiPoint layout into ``out_dir``.

    Pairs are rendered in ``workers`` processes (0: one per CPU); each pair's seed depends on
    the flight and its index only, so the files do not depend on the number of workers. The
    folder is written under a temporary name and renamed at the end, so an interrupted run
    leaves no half-written dataset. The files' bytes depend on ``params`` alone, not on the
    machine, the time or the number of workers (issue 14: the renderer's arithmetic is exact, see
    :mod:`xspec.data.synthetic.exact`, and :class:`~xspec.data.hdf5.PairWriter` writes
    reproducible files).

    Returns:
        {"train_pairs": int, "test_pairs": int, "bytes": int}
    """
    return _generate(params.seed, params.height, params.width, params.flights, out_dir,
                     ("train", "test"), workers)  # fmt: skip


def generate_test_set(
    seed: int,
    height: int,
    width: int,
    flights: Sequence[FlightParams],
    out_dir: str | Path,
    workers: int = 0,
) -> dict:
    """Render the test flights of ``flights`` into ``test.hdf5`` and ``test_labels.hdf5`` of
    ``out_dir`` (the second test set), as :func:`generate_dataset` renders its test files: the
    same renderer, pair seeds, keys and writer, so the bytes depend on the arguments alone.

    Returns:
        {"test_pairs": int, "bytes": int}
    """
    return _generate(seed, height, width, flights, out_dir, ("test",), workers)


def _generate(
    seed: int,
    height: int,
    width: int,
    flights: Sequence[FlightParams],
    out_dir: str | Path,
    splits: Sequence[str],
    workers: int,
) -> dict:
    out_dir = Path(out_dir)
    tmp = out_dir.with_name(out_dir.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    workers = workers or os.cpu_count() or 1
    files = {
        "train": (FILE_NAMES["train_images"], FILE_NAMES["train_labels"]),
        "test": (FILE_NAMES["test_images"], FILE_NAMES["test_labels"]),
    }
    counts = {}
    with ProcessPoolExecutor(workers, mp_context=_pool_context()) as pool:
        for split in splits:
            images, labels = files[split]
            jobs = list(_jobs(seed, height, width, flights, split))
            rendered = pool.map(_render, [job for _, _, job in jobs], chunksize=2)
            with PairWriter(tmp / images, tmp / labels) as writer:
                bar = tqdm(rendered, total=len(jobs), desc=f"synthesize {split}", unit="pair")
                for (key, flight, _), pair in zip(jobs, bar, strict=True):
                    writer.write(
                        key, pair.optical, pair.thermal, pair.keypoints, {"flight": flight}
                    )
            counts[f"{split}_pairs"] = len(jobs)
    shutil.rmtree(out_dir, ignore_errors=True)
    os.replace(tmp, out_dir)
    counts["bytes"] = sum(p.stat().st_size for p in out_dir.iterdir())
    return counts
