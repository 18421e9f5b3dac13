"""DVC stage `predict@<method>`: one method on every pipeline it has, over the test set.

Writes the method's predictions (features, matches, estimates) to one HDF5 file; the score
stage computes every metric from it. A method that cannot run (SuperPoint without its weights)
writes a file that says "not run" and why, with no pair in it; it never writes a number.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from xspec.errors import reports_user_errors
from xspec.params import load_params, pick


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--method", required=True)
    parser.add_argument("--split", required=True, help="the split manifest (JSON)")
    parser.add_argument("--out", required=True, help="folder of the predictions file")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    spec = pick(params.evaluate.methods, args.method, "evaluate.methods", args.params)

    from xspec.data.split import read_split
    from xspec.evaluation.predict import FILE, predict, write_predictions
    from xspec.evaluation.protocol import protocol_keys, protocol_pairs
    from xspec.methods import MethodNotRun
    from xspec.methods.registry import build_method
    from xspec.registration.interface import build_pipelines

    split = read_split(args.split)
    out = Path(args.out) / FILE
    pipelines = build_pipelines(spec.pipelines, params.evaluate)
    try:
        method = build_method(args.method, spec, params.evaluate.fast_inference)
    except MethodNotRun as err:
        write_predictions(out, args.method, spec.kind, spec.pipelines, [], not_run=str(err))
        print(f"predict@{args.method}: not run: {err}")
        return 0
    n = len(protocol_keys(split.test, params.evaluate))
    pairs = protocol_pairs(split.test, params.evaluate)
    predictions = predict(args.method, method, pipelines, pairs, n, spec.rotation_search)
    count = write_predictions(
        out, args.method, spec.kind, spec.pipelines, predictions,
        rotation_search=spec.rotation_search,
    )  # fmt: skip
    print(f"predict@{args.method}: {count} pairs, {', '.join(spec.pipelines)} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
