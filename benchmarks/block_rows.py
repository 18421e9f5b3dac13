"""Soft matching's block rows in the study's own loop: ``predict`` of one method over test pairs.

    python benchmarks/block_rows.py [--method xfeat_net] [--pairs 16] [--rows 512 128]

``xspec.registration.match`` scores blocks of source rows at a time without autograd. An
isolated benchmark of one pair's keypoints and soft matches (``speed.py`` section 5) can favour a
block size that the evaluation loop, with its other allocations between calls, does not. This
runs the loop itself (the method's features, every pipeline it has, its rotation search) for
each block size in turn, then again in the reverse order, and prints the seconds in all and of
the weighted pipeline. Needs a finished ``dvc repro`` (the split, the method's checkpoint).
Measures and prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import itertools
import time
from unittest import mock

from xspec.data.split import read_split
from xspec.evaluation.predict import predict
from xspec.evaluation.protocol import protocol_pairs
from xspec.methods.registry import build_method
from xspec.params import load_params
from xspec.registration import match
from xspec.registration.interface import build_pipelines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--split", default="data/split.json")
    parser.add_argument("--method", default="xfeat_net")
    parser.add_argument("--pairs", type=int, default=16)
    parser.add_argument("--rows", type=int, nargs="+", default=[512, 128])
    args = parser.parse_args()
    evaluate = load_params(args.params).evaluate
    spec = evaluate.methods[args.method]
    method = build_method(args.method, spec, evaluate.fast_inference)
    pipelines = build_pipelines(spec.pipelines, evaluate)
    test = read_split(args.split).test
    for rows in args.rows + args.rows[::-1]:
        pairs = list(itertools.islice(protocol_pairs(test, evaluate), args.pairs))
        with mock.patch.object(match, "_ROWS_PER_BLOCK", rows):
            start = time.perf_counter()
            out = list(
                predict(args.method, method, pipelines, pairs, len(pairs), spec.rotation_search)
            )
            seconds = time.perf_counter() - start
        weighted = sum(p.seconds.get("weighted", 0.0) for p in out)
        print(f"{args.method}, blocks of {rows} rows: {seconds:.1f} s, weighted {weighted:.1f} s")


if __name__ == "__main__":
    main()
