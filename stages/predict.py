"""DVC stage `predict@<method>`: one method on every pipeline it has, over the test set.

Writes the method's predictions (features, matches, estimates) to one HDF5 file; the score
stage computes every metric from it. A method that cannot run (SuperPoint without its weights)
writes a file that says "not run" and why, with no pair in it; it never writes a number.
"""

from __future__ import annotations

import argparse
import sys

from xspec.errors import reports_user_errors
from xspec.params import load_params, pick


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--method", required=True)
    parser.add_argument("--split", required=True, help="the split manifest (JSON)")
    parser.add_argument("--out", required=True, help="folder of the predictions file")
    parser.add_argument(
        "--settings",
        help="the method's settings file (results/settings/<method>.json, the DVC dependency "
        "that stands for its params); checked against --params before any work",
    )
    args = parser.parse_args(argv)
    params = load_params(args.params)
    spec = pick(params.evaluate.methods, args.method, "evaluate.methods", args.params)
    if args.settings is not None:
        from xspec.evaluation.settings import check_settings

        check_settings(args.settings, args.method, params.evaluate, args.params)

    from xspec.data.split import read_split
    from xspec.evaluation.runner import predict_method

    split = read_split(args.split)
    run = predict_method(args.method, spec, params.evaluate, split.test, args.out)
    if run.not_run:
        print(f"predict@{args.method}: not run: {run.not_run}")
    else:
        print(
            f"predict@{args.method}: {run.pairs} pairs, {', '.join(spec.pipelines)} -> {run.path}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
