"""The ``xspec`` command."""

from __future__ import annotations

import argparse
import sys

from xspec.errors import reports_user_errors


def _params_check(args: argparse.Namespace) -> int:
    from xspec.params import load_params

    load_params(args.file)
    print(f"{args.file}: valid")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="xspec", description="Cross-spectral point features: the study's command line."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    params = sub.add_parser("params", help="work with params.yaml")
    params_sub = params.add_subparsers(dest="params_command", required=True)
    check = params_sub.add_parser("check", help="validate a params file (exit 0 when valid)")
    check.add_argument("file", nargs="?", default="params.yaml")
    check.set_defaults(func=_params_check)
    return parser


@reports_user_errors
def _run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


def main(argv: list[str] | None = None) -> int:
    return _run(argv)


if __name__ == "__main__":
    sys.exit(main())
