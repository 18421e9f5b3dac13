"""Successes per flight, RANSAC seed and threshold, summed over the logs of one network judged on
several validation sets by ``scripts/weight_interpolation.py``.

    python scripts/validation_summary.py NAME=LOG[,LOG...] [NAME=LOG...] [--px 5 10 25]

Each ``NAME`` is one network (one training at one alpha); its ``LOG``s are the
``alpha_<a>.log`` files of that network on disjoint sets of flights (e.g. ``--flights hours`` and
``--flights haze``), read with the same parser as the judge's
(:func:`weight_interpolation.successes`). Prints, per threshold, a Markdown table: each flight's
successes per seed, the total per seed and its mean over the seeds.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

_JUDGE = Path(__file__).resolve().parent / "weight_interpolation.py"


def _judge_module():
    spec = importlib.util.spec_from_file_location("weight_interpolation", _JUDGE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def combined(logs: list[Path], px: float, parse) -> dict[str, list[int]]:
    """flight -> successes at ``px`` per seed, over ``logs`` (whose flights must not overlap)."""
    out: dict[str, list[int]] = {}
    for log in logs:
        for flight, counts in parse(log, px).items():
            if flight in out:
                sys.exit(f"{log}: flight {flight} is in another log of the same network too")
            out[flight] = counts
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("networks", nargs="+", help="NAME=LOG[,LOG...]")
    ap.add_argument("--px", type=float, nargs="+", default=[5.0, 10.0, 25.0])
    args = ap.parse_args()
    parse = _judge_module().successes
    networks = []
    for spec in args.networks:
        name, _, logs = spec.partition("=")
        if not logs:
            sys.exit(f"{spec!r}: expected NAME=LOG[,LOG...]")
        networks.append((name, [Path(p) for p in logs.split(",")]))
    for px in args.px:
        rows = [(name, combined(logs, px, parse)) for name, logs in networks]
        flights = sorted({f for _, counts in rows for f in counts})
        print(f"\nsuccesses at {px:g} px per RANSAC seed")
        print("| network | " + " | ".join(flights) + " | all | mean |")
        print("| --- " * (len(flights) + 3) + "|")
        for name, counts in rows:
            missing = [f for f in flights if f not in counts]
            if missing:
                sys.exit(f"{name}: no log holds flight(s) {', '.join(missing)}")
            total = [sum(c) for c in zip(*(counts[f] for f in flights), strict=True)]
            cells = " | ".join(", ".join(map(str, counts[f])) for f in flights)
            mean = sum(total) / len(total)
            print(f"| {name} | {cells} | {', '.join(map(str, total))} | {mean:.1f} |")


if __name__ == "__main__":
    main()
