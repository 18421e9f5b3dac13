"""DVC stage `predict_settings`: each method's share of `evaluate`, one file per method.

Writes `<out>/<method>.json` for every method of `evaluate.methods` (the test protocol, the
method's entry, its pipelines' settings; `xspec.evaluation.settings`). Each `predict@<method>`
stage depends on its own file, so that a change of one pipeline's settings reruns only the
methods that run that pipeline.
"""

from __future__ import annotations

import argparse
import sys

from xspec.errors import reports_user_errors
from xspec.params import load_params


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", required=True, help="folder of the settings files")
    args = parser.parse_args(argv)
    params = load_params(args.params)

    from xspec.evaluation.settings import write_settings

    paths = write_settings(params.evaluate, args.out)
    print(f"predict_settings: {len(paths)} methods -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
