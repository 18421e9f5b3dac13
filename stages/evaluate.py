"""DVC stage `evaluate@<method>`: one method on every pipeline it has, over the test set.

Writes per-pair rows (registration, features, matches as CSV) and a summary JSON declared as DVC
metrics. A method that cannot run (SuperPoint without its weights) writes empty rows and a
summary that says "not run" and why; it never writes a number.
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
    parser.add_argument("--out", required=True, help="folder of the per-pair CSV files")
    parser.add_argument("--summary", required=True, help="the summary JSON (DVC metrics)")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    spec = pick(params.evaluate.methods, args.method, "evaluate.methods", args.params)

    from xspec.data.split import read_split
    from xspec.evaluation.evaluate import (
        Rows,
        evaluate_method,
        protocol_pairs,
        summarise,
        write_rows,
    )
    from xspec.methods import MethodNotRun, get_method

    split = read_split(args.split)
    options = dict(spec.options)
    if spec.kind == "learned":
        options.update(
            checkpoint=spec.source, name=args.method, fast=params.evaluate.fast_inference
        )
    try:
        method = get_method(spec.kind, **options)
    except MethodNotRun as err:
        write_rows(Rows(), {"not_run": str(err)}, Path(args.out), Path(args.summary))
        print(f"evaluate@{args.method}: not run: {err}")
        return 0
    n = len(split.test.keys) if not params.evaluate.max_pairs else params.evaluate.max_pairs
    pairs = protocol_pairs(split.test, params.evaluate)
    rows = evaluate_method(args.method, method, spec.pipelines, pairs, params.evaluate, n)
    summary = summarise(rows, params.evaluate)
    write_rows(rows, summary, Path(args.out), Path(args.summary))
    for pipeline in spec.pipelines:
        s = summary[pipeline]
        rates = "  ".join(f"{k} {v:.3f}" for k, v in s.items() if k.startswith("success"))
        print(f"evaluate@{args.method} [{pipeline}]: {s['pairs']} pairs  {rates}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
