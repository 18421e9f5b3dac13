"""DVC stages `score` and `second_test_score`: per-pair metrics of every method from its
predictions.

Reads ``<predictions>/<method>/predictions.h5`` of each method of ``evaluate.methods`` (with
``--second-test``: of ``second_test.methods``, the second test set's predictions) and writes
``<out>/<method>/{registration,features,matches}.csv`` and ``method.json``. It reads only
``evaluate.thresholds`` (and the method list), so changing a threshold reruns this stage and the
report, never a network.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from xspec.errors import UserError, reports_user_errors
from xspec.params import load_params


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--predictions", required=True, help="folder of results/predict/<m>")
    parser.add_argument("--out", required=True, help="folder of the per-pair CSV files")
    parser.add_argument(
        "--second-test", action="store_true",
        help="score the methods of second_test.methods (the second test set's predictions)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    params = load_params(args.params)

    from xspec.evaluation.predict import FILE, read_header
    from xspec.evaluation.score import score_file

    methods = list(params.second_test.methods if args.second_test else params.evaluate.methods)
    files = {m: Path(args.predictions) / m / FILE for m in methods}
    for m, path in files.items():  # every input is checked before any output is written
        header = read_header(path)
        if header.method != m:
            raise UserError(f"{path}: predictions of {header.method!r}, expected {m!r}")
    for m, path in files.items():
        rows = score_file(path, params.evaluate.thresholds, Path(args.out) / m)
        print(f"score {m}: {len(rows.registration)} registrations, {len(rows.matches)} matches")
    return 0


if __name__ == "__main__":
    sys.exit(main())
