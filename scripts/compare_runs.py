"""Compare two finished default-study checkouts: per-pair rows, trained weights, data.

    python scripts/compare_runs.py OLD_CHECKOUT NEW_CHECKOUT

Rows are read from ``results/score/<method>/`` (or the older ``results/evaluate/<method>/``
layout) and compared field by field, timing columns excepted; weights and data by the md5s in
each checkout's ``dvc.lock``. It printed, for the refactoring of issue 13 (f4c56ae against
b1525f0, both run on the same machine): 720 registration, 384 feature and 27145 match rows, 0
differences; 9/9 weights identical; data/synthetic identical.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import yaml

TIMING = {"seconds_features", "seconds_registration"}


def _rows_dir(root: Path, method: str) -> Path:
    new = root / "results/score" / method
    return new if new.is_dir() else root / "results/evaluate" / method


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _outs(lock: Path) -> dict[str, str]:
    stages = yaml.safe_load(lock.read_text())["stages"]
    return {o["path"]: o["md5"] for s in stages.values() for o in s.get("outs", [])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    args = parser.parse_args()
    methods = sorted(p.name for p in (args.new / "results/score").iterdir() if p.is_dir())
    counts, differences = {"registration": 0, "features": 0, "matches": 0}, 0
    for method in methods:
        for table in counts:
            name = f"{table}.csv"
            a = _rows(_rows_dir(args.old, method) / name)
            b = _rows(_rows_dir(args.new, method) / name)
            if len(a) != len(b):
                print(f"{method} {table}: {len(a)} rows against {len(b)}")
                differences += 1
                continue
            for ra, rb in zip(a, b, strict=True):
                for key in ra.keys() & rb.keys() - TIMING:
                    if ra[key] != rb[key]:
                        differences += 1
                        if differences <= 10:
                            print(f"{method} {table} {key}: {ra[key]} against {rb[key]}")
            counts[table] += len(a)
    print(f"rows compared: {counts}, differences: {differences}")
    a, b = _outs(args.old / "dvc.lock"), _outs(args.new / "dvc.lock")
    weights = [k for k in a if k.endswith(".pt")]
    changed = [k for k in weights if a[k] != b.get(k)]
    print(
        f"weights: {len(weights) - len(changed)}/{len(weights)} identical md5; changed: {changed}"
    )
    data = "data/synthetic"
    print(f"{data}: {'identical' if a.get(data) == b.get(data) else 'different'} md5")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
