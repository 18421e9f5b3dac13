"""DVC stage `report`: the results database, the paper's tables and the figures.

Builds the DuckDB database from the score stages' per-pair CSV files, the first test set's and
the second, held-out one's (and the views of ``reports/sql/views.sql``), runs the SQL files of
the tables on it, writes them as markdown with the paper's numbers beside ours, draws the
figures from the database and the exported predictions, and writes the headline success rates
(read from the views) as DVC metrics.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from xspec.errors import reports_user_errors
from xspec.params import load_params

FIGURES = ("ace_boxplot.png", "success_curves.png", "alignment_overlays.png", "matches.png")


def git_rev() -> str:
    """The commit the workspace is at ("unknown" outside a git repository)."""
    out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    return out.stdout.strip() if out.returncode == 0 else "unknown"


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--split", required=True, help="the split manifest (test images)")
    parser.add_argument("--results", required=True, help="folder of results/score/<method>")
    parser.add_argument("--predictions", required=True, help="folder of results/predict/<m>")
    parser.add_argument(
        "--second-test", required=True, help="folder of results/second_test/score/<method>"
    )
    parser.add_argument("--sql", required=True, help="folder of the views' and tables' SQL")
    parser.add_argument("--paper", required=True, help="the paper's numbers (YAML)")
    parser.add_argument("--db", required=True, help="the DuckDB file to (re)create")
    parser.add_argument("--tables", required=True, help="the markdown tables to write")
    parser.add_argument("--figures", required=True, help="folder of the figures (PNG)")
    parser.add_argument("--metrics", required=True, help="headline metrics JSON (DVC metrics)")
    args = parser.parse_args(argv)
    params = load_params(args.params)

    from xspec.data.split import read_split
    from xspec.evaluation.results import build_database, open_database
    from xspec.report.figures import ace_boxplot, success_curves
    from xspec.report.overlays import alignment_overlays, matches_figure
    from xspec.report.tables import load_paper, write_report

    split = read_split(args.split)
    load_paper(args.paper)  # a bad paper file fails before any work
    methods = list(params.evaluate.methods)
    counts = build_database(
        args.db,
        {m: Path(args.results) / m for m in methods},
        params,
        git_rev(),
        Path(args.sql) / "views.sql",
        {m: Path(args.second_test) / m for m in params.second_test.methods},
    )
    print(f"{args.db}: " + ", ".join(f"{n} {table}" for table, n in counts.items()))
    metrics = write_report(args.db, args.sql, args.paper, args.tables, args.metrics)
    print(f"{args.tables}, {args.metrics}: {sum(len(v) for v in metrics.values())} results")

    figures = Path(args.figures)
    source = params.evaluate.source_spectrum
    con = open_database(args.db)
    try:
        ace_boxplot(con, figures / FIGURES[0])
        success_curves(con, figures / FIGURES[1])
        alignment_overlays(con, split.test.images, source, figures / FIGURES[2])
        matches_figure(
            con, split.test.images, args.predictions, source, params.report.match_methods,
            figures / FIGURES[3],
        )  # fmt: skip
    finally:
        con.close()
    print("figures: " + ", ".join(str(figures / f) for f in FIGURES))
    return 0


if __name__ == "__main__":
    sys.exit(main())
