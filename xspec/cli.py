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


def _register(args: argparse.Namespace) -> int:
    import numpy as np

    from xspec.params import load_params
    from xspec.register import DIRECTION, register_files

    params = load_params(args.params).evaluate
    out = register_files(
        args.thermal, args.visible, args.method, args.pipeline, params, args.out,
        args.rotation_search,
    )  # fmt: skip
    reg, record = out.registration, out.record
    print(f"{record['method']} ({record['pipeline']}): homography {DIRECTION}")
    if record["rotation_search"]:
        print(f"rotation search: best with the thermal image rotated by {reg.rotation} degrees")
    print(np.array2string(reg.homography, precision=6, suppress_small=True))
    print(f"{reg.n_matches} matches, {reg.n_inliers} inliers")
    if reg.warning:
        print(f"warning: the estimate is implausible: {reg.warning}", file=sys.stderr)
    print("wrote " + ", ".join(str(path) for path in out.files.values()))
    return 0


def _export(args: argparse.Namespace) -> int:
    import importlib.util

    from xspec.errors import UserError, check_output_file
    from xspec.model.export import check_onnx, check_opset, export_model
    from xspec.model.io import load_model

    check_opset(args.opset, "--opset")
    check_output_file(args.onnx, "--onnx")
    model = load_model(args.checkpoint)
    path = export_model(model, args.onnx, opset=args.opset)
    print(f"wrote {path}")
    if importlib.util.find_spec("onnxruntime") is not None:
        try:
            diff = check_onnx(model, path, sizes=((1, 64, 96), (2, 120, 160)))
        except UserError as err:  # e.g. an opset newer than the installed onnxruntime runs
            print(f"warning: not compared with torch: {err}", file=sys.stderr)
            return 0
        print(
            "onnxruntime vs torch, max |diff|: "
            + ", ".join(f"{k} {v:.2e}" for k, v in diff.items())
        )
    return 0


def _query(args: argparse.Namespace) -> int:
    from pathlib import Path

    from xspec.errors import UserError
    from xspec.evaluation.results import open_database
    from xspec.query import QueryInterrupted, parse_max_rows, parse_timeout, run_query
    from xspec.report.formats import render

    timeout, max_rows = parse_timeout(args.timeout), parse_max_rows(args.max_rows)
    if args.file is not None:
        if args.sql is not None:
            raise UserError("give the SQL either as an argument or with --file, not both")
        if not Path(args.file).is_file():
            raise UserError(f"{args.file}: SQL file not found")
        sql = Path(args.file).read_text()
    elif args.sql is not None:
        sql = args.sql
    else:
        raise UserError("no SQL given (an argument, or --file PATH)")
    con = open_database(args.db)
    try:
        result, cut = run_query(con, sql, timeout, max_rows)
    except QueryInterrupted as err:
        print(f"error: {err}", file=sys.stderr)
        return 130  # as a shell reports a command stopped by SIGINT
    finally:
        con.close()
    sys.stdout.write(render(result.columns, result.rows, args.format))
    if cut:
        print(f"note: output cut at {max_rows} rows (--max-rows)", file=sys.stderr)
    return 0


def _experiments_collect(args: argparse.Namespace) -> int:
    from xspec.experiments import collect

    summary = collect(args.repo, args.out, all_commits=args.all_commits, wait=args.wait)
    loaded = sum(ok for _, ok, _ in summary)
    print(f"{args.out}: {loaded} of {len(summary)} experiments loaded (workspace included)")
    for name, ok, reason in summary:
        if not ok:
            print(f"  {name}: no rows: {reason}")
    return 0


def _experiments_sweep(args: argparse.Namespace) -> int:
    from xspec.errors import UserError
    from xspec.experiments import sweep_commands

    grid = {}
    for item in args.weights:
        weight, sep, values = item.partition("=")
        if not sep:
            raise UserError(f"{item}: give WEIGHT=v1,v2,...")
        grid[weight.strip()] = values
    queue, run = sweep_commands(args.repo, args.variant, grid, args.name, args.jobs)
    return _run_queue(args, queue, run)


def _experiments_seeds(args: argparse.Namespace) -> int:
    from xspec.experiments import seeds_commands

    queue, run = seeds_commands(args.repo, args.seeds, args.name, args.jobs)
    return _run_queue(args, queue, run)


def _run_queue(args: argparse.Namespace, queue: list[str], run: list[str]) -> int:
    """Print and run the queueing command (and, with --run, the queue); exit 2 naming the
    experiments that failed."""
    import shlex
    import subprocess

    from xspec.errors import UserError

    for cmd in (queue, run) if args.run else (queue,):
        print("$ " + shlex.join(["dvc", *cmd[3:]]), flush=True)
        if subprocess.run(cmd, cwd=args.repo, check=False).returncode != 0:
            raise UserError(f"`dvc {' '.join(cmd[3:5])}` failed (see its output above)")
    if not args.run:
        print("queued; run them with `dvc exp run --run-all` (or `dvc queue start`)")
        return 0
    from xspec.experiments import list_experiments

    failed = [e.name for e in list_experiments(args.repo) if e.state == "failed"]
    if failed:
        raise UserError(f"experiments failed: {', '.join(failed)} (`dvc queue logs <name>`)")
    return 0


def _experiments_success(args: argparse.Namespace) -> int:
    from pathlib import Path

    from xspec.errors import UserError
    from xspec.evaluation.results import open_database, query
    from xspec.experiments import with_intervals
    from xspec.report.formats import render

    if not Path(args.file).is_file():
        raise UserError(f"{args.file}: SQL file not found")
    con = open_database(args.db)
    try:
        result = query(con, Path(args.file).read_text())
    finally:
        con.close()
    columns, rows = with_intervals(result.columns, result.rows)
    sys.stdout.write(render(columns, rows, args.format))
    return 0


def _experiments_trainings(args: argparse.Namespace) -> int:
    from xspec.trainings import trainings_report

    names = [n.strip() for n in (args.experiments or "").split(",") if n.strip()] or None
    sys.stdout.write(trainings_report(args.db, names, args.file))
    return 0


def _queue_options(parser: argparse.ArgumentParser) -> None:
    """The options of a command that queues DVC experiments (sweep, seeds)."""
    parser.add_argument("--name", "-n", help="experiment names <name>-1, <name>-2, ...")
    parser.add_argument("--run", action="store_true", help="then run the queue")
    parser.add_argument("--jobs", "-j", type=int, default=1, help="experiments at a time")
    parser.add_argument("--repo", default=".", help="the project (default: here)")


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

    register = sub.add_parser(
        "register",
        help="register a thermal image onto a visible one (prints and writes the homography)",
        description="Estimate the homography thermal -> visible with a checkpoint or a baseline, "
        "using the evaluation's pipeline settings; writes homography.json, overlay.png and "
        "matches.png (all of them, or none if one cannot be written; a failed estimate writes "
        "no overlay). Each image may have at most 64 megapixels.",
    )
    register.add_argument("thermal", help="thermal image file (the source, <= 64 megapixels)")
    register.add_argument("visible", help="visible image file (the target, <= 64 megapixels)")
    register.add_argument(
        "--method",
        required=True,
        help="a checkpoint (.pt), an evaluate.methods entry of the params file, or a baseline "
        "(sift, orb, lghd)",
    )
    register.add_argument(
        "--pipeline",
        choices=["classical", "weighted"],
        default=None,
        help="default: weighted for checkpoints, classical for baselines",
    )
    register.add_argument(
        "--rotation-search",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also register the thermal image rotated by 90, 180 and 270 degrees and keep the "
        "estimate with the most inliers (default: the evaluate.methods entry's rotation_search, "
        "off for checkpoints and baselines)",
    )
    register.add_argument("--params", default="params.yaml", help="its evaluate section is used")
    register.add_argument("--out", default="register_out", help="output folder")
    register.set_defaults(func=_register)

    export = sub.add_parser("export", help="export a checkpoint's network to ONNX")
    export.add_argument("checkpoint", help="a .pt checkpoint written by xspec")
    export.add_argument("--onnx", required=True, help="the ONNX file to write")
    export.add_argument(
        "--opset",
        type=int,
        default=None,
        help="ONNX opset, from 18 (torch's exporter's own) to the newest the installed onnx "
        "package knows (default: torch's, 20 in torch 2.13)",
    )
    export.set_defaults(func=_export)

    query = sub.add_parser(
        "query",
        help="run SQL on the results database (tables registration, features, matches, "
        "methods, runs)",
    )
    query.add_argument("sql", nargs="?", help='the query, e.g. "SELECT * FROM methods"')
    query.add_argument("--file", "-f", help="read the query from this file instead")
    query.add_argument("--db", default="reports/results.duckdb", help="the DuckDB file")
    query.add_argument("--format", choices=("table", "csv", "json"), default="table")
    query.add_argument(
        "--timeout", default="300", metavar="SECONDS",
        help="stop the query after this long (default 300; 0: no limit); Ctrl-C stops it too",
    )  # fmt: skip
    query.add_argument(
        "--max-rows", default="10000", metavar="N",
        help="print at most N rows, with a note when there are more (default 10000; 0: all)",
    )  # fmt: skip
    query.set_defaults(func=_query)

    experiments = sub.add_parser(
        "experiments", help="every DVC experiment's per-pair results in one DuckDB file"
    )
    exp_sub = experiments.add_subparsers(dest="experiments_command", required=True)
    exp_collect = exp_sub.add_parser(
        "collect",
        help="read every experiment of `dvc exp show` (and the workspace) from its commit "
        "into one database: the results tables with experiment and rev columns, experiments "
        "(one row each, every params key a column), params, and the views per experiment",
    )
    exp_collect.add_argument("--out", default="reports/experiments.duckdb", help="DuckDB file")
    exp_collect.add_argument("--repo", default=".", help="the project (default: here)")
    exp_collect.add_argument(
        "--all-commits", action="store_true", help="experiments of every commit, not only HEAD's"
    )
    exp_collect.add_argument(
        "--wait", type=float, default=300.0, metavar="SECONDS",
        help="how long to wait for another collect writing the same --out (default 300)",
    )  # fmt: skip
    exp_collect.set_defaults(func=_experiments_collect)
    exp_sweep = exp_sub.add_parser(
        "sweep",
        help="queue a grid over one fine-tuning variant's loss weights as DVC experiments "
        "(dvc exp run --queue -S, the checkpoints copied in) and, with --run, run it",
    )
    exp_sweep.add_argument("variant", help="a finetune.variants key, e.g. transfer")
    exp_sweep.add_argument(
        "weights",
        nargs="+",
        help="WEIGHT=v1,v2,... with WEIGHT one of transfer, corner, frobenius, descriptor, "
        "detector (lambda_T, C, F, D, K); several give their product",
    )
    _queue_options(exp_sweep)
    exp_sweep.set_defaults(func=_experiments_sweep)
    exp_seeds = exp_sub.add_parser(
        "seeds",
        help="queue another training of every fine-tuning variant per seed as DVC experiments "
        "(dvc exp run --queue -S finetune.train.seed=..., the checkpoints copied in) and, with "
        "--run, run them; then collect and `xspec experiments trainings`",
    )
    exp_seeds.add_argument("seeds", help="comma-separated seeds, e.g. 1,2")
    _queue_options(exp_seeds)
    exp_seeds.set_defaults(func=_experiments_seeds)
    exp_success = exp_sub.add_parser(
        "success",
        help="run a query with successes and pairs columns (default reports/sql/"
        "sweep_success.sql) and add each row's 95 %% Clopper-Pearson interval (low, high)",
    )
    exp_success.add_argument("--db", default="reports/experiments.duckdb", help="DuckDB file")
    exp_success.add_argument("--file", "-f", default="reports/sql/sweep_success.sql")
    exp_success.add_argument("--format", choices=("table", "csv", "json"), default="table")
    exp_success.set_defaults(func=_experiments_success)
    exp_trainings = exp_sub.add_parser(
        "trainings",
        help="Table IV pooled over experiments that are trainings with other seeds: per "
        "task-loss variant against its reference and its start, the exact sign-flip test "
        "over test pairs, bootstrap intervals and Holm's correction",
    )
    exp_trainings.add_argument("--db", default="reports/experiments.duckdb", help="DuckDB file")
    exp_trainings.add_argument("--file", "-f", default="reports/sql/training_pairs.sql")
    exp_trainings.add_argument(
        "--experiments",
        help="comma-separated experiment names (default: the workspace and the experiments "
        "whose only change is finetune.train.seed, one per seed)",
    )
    exp_trainings.set_defaults(func=_experiments_trainings)
    return parser


@reports_user_errors
def _run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


def main(argv: list[str] | None = None) -> int:
    return _run(argv)


if __name__ == "__main__":
    sys.exit(main())
