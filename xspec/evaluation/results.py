"""The results database: DuckDB tables built from the per-pair CSV files of the score stage.

Tables (one row per ...):

- ``registration``: pair and pipeline of a method. ``method, pipeline, pair, flight`` (VARCHAR),
  ``ace`` (DOUBLE px, ``+inf`` for a failure), ``n_matches, n_inliers`` (INTEGER), ``failed``
  (BOOLEAN), ``reason`` (VARCHAR, '' when none), ``seconds_features, seconds_registration,
  seconds`` (DOUBLE, ``seconds`` their sum), ``h_gt_0..8, h_est_0..8`` (DOUBLE, row-major 3x3
  source -> target; ``h_est_*`` NULL for a failure).
- ``features``: pair of a method on the classical pipeline. ``method, pair, flight``,
  ``n_keypoints`` (mean of the two images), ``repeatability, matching_score, mma`` (DOUBLE, NULL
  where undefined, e.g. MMA without a match), ``n_gt_source, n_gt_target`` (INTEGER, the
  ground-truth correspondences of each direction: source keypoints with a target detection
  within ``evaluate.thresholds.correct_px`` of ``H q_s``, target keypoints with a source
  detection within it of ``H^-1 q_t``; mAP's recall denominators).
- ``matches``: mutual-nearest-neighbour match of the classical pipeline. ``method, pair``,
  ``distance`` (DOUBLE, L2 or Hamming bits), ``correct`` (BOOLEAN, source -> target: ``||H q_s -
  q_t|| <= correct_px`` in target pixels), ``correct_source`` (BOOLEAN, target -> source:
  ``||H^-1 q_t - q_s|| <= correct_px`` in source pixels), ``idx`` (BIGINT, the match's row
  number in its method's file, 0-based: the tie-break of the mAP ranking).
- ``methods``: method of ``evaluate.methods`` that was given. ``method``, ``position`` (its
  place in params), ``kind, source``, ``pipelines`` (VARCHAR[]), ``options`` (JSON),
  ``threshold`` (DOUBLE, the learned detector's heatmap threshold, NULL for a baseline),
  ``not_run`` (VARCHAR reason, NULL when the method ran).
- ``variants``: fine-tuning variant of ``finetune.variants``. ``variant``, ``position`` (its
  place in params), ``init`` (the pretraining variant it starts from), ``corner, frobenius,
  transfer, descriptor, detector`` (DOUBLE, its loss weights lambda).
- ``second_test_registration``, ``second_test_features``, ``second_test_matches``,
  ``second_test_methods``: the same columns and keys as ``registration``, ``features``,
  ``matches`` and ``methods``, for the second, held-out test set (the ``second_test`` and
  ``second_test_score`` stages; ``second_test_methods`` holds the methods of
  ``second_test.methods``, ``position`` their place in ``evaluate.methods``). Its pairs are
  kept in tables of their own rather than in the first test set's with a ``test_set`` column,
  so every existing table, view and query (the figures', ``xspec query``'s, the experiments
  database's, which copies ``registration`` and the other four) reads the first test set
  exactly as before, and a query can never mix the two sets by forgetting a filter. Empty when
  the report is built without them.
Views (their one definition is ``reports/sql/views.sql``, created by :func:`build_database`):

- ``method_features`` (a view): one row per method with classical features: ``pairs``,
  ``n_keypoints, repeatability, matching_score, mma`` (per-pair means over defined values) and
  ``map`` (MultiPoint's: all the method's matches pooled, area under the interpolated
  precision-recall curve with recall over the ground-truth correspondences, the mean of the two
  directions), the numbers of Tables II and III.
- ``method_success`` (a view): one row per method, pipeline of the method and success threshold
  ``eps`` of the run: ``pairs, successes, success`` (a failure counts as one), the numbers of
  Tables I and IV.
- ``test_set_success`` (a view): the one definition of success, over both test sets:
  ``test_set`` (``'test'``: ``methods`` and ``registration``; ``'second_test'``: the
  ``second_test_*`` tables) then ``method_success``'s columns. ``method_success`` is its
  ``'test'`` rows and ``second_test_success`` its ``'second_test'`` rows, both without
  ``test_set``; the table "Second test set" reads it.
- ``runs``: the one run the rows come from. ``run`` (VARCHAR, a hash of rev and params),
  ``created`` (TIMESTAMP, UTC), ``git_rev`` (VARCHAR), ``params`` (JSON, the whole params.yaml).

NaN in a CSV becomes NULL (so ``avg`` is the per-pair mean over defined values, as ``nanmean``);
a NaN ACE becomes ``+inf`` (a failure).
"""

from __future__ import annotations

import csv
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import duckdb

from xspec.atomic import WriteError, atomic_path, is_write_refused, refused_reason
from xspec.errors import UserError
from xspec.methods.learned import DEFAULT_THRESHOLD
from xspec.params import Params

H_COLUMNS = [f"h_gt_{i}" for i in range(9)] + [f"h_est_{i}" for i in range(9)]

# Column types of the CSV files as xspec.evaluation.score.write_rows writes them (same order).
REGISTRATION_CSV: dict[str, str] = {
    "method": "VARCHAR", "pipeline": "VARCHAR", "pair": "VARCHAR", "flight": "VARCHAR",
    "ace": "DOUBLE", "n_matches": "INTEGER", "n_inliers": "INTEGER", "failed": "BOOLEAN",
    "reason": "VARCHAR", "seconds_features": "DOUBLE", "seconds_registration": "DOUBLE",
    **dict.fromkeys(H_COLUMNS, "DOUBLE"),
}  # fmt: skip
FEATURES_CSV: dict[str, str] = {
    "method": "VARCHAR", "pair": "VARCHAR", "flight": "VARCHAR", "n_keypoints": "DOUBLE",
    "repeatability": "DOUBLE", "matching_score": "DOUBLE", "mma": "DOUBLE",
    "n_gt_source": "INTEGER", "n_gt_target": "INTEGER",
}  # fmt: skip
MATCHES_CSV: dict[str, str] = {
    "method": "VARCHAR", "pair": "VARCHAR", "distance": "DOUBLE", "correct": "BOOLEAN",
    "correct_source": "BOOLEAN",
}  # fmt: skip


def _methods_table(name: str) -> str:
    return f"""
CREATE TABLE {name} (
    method VARCHAR PRIMARY KEY, position INTEGER, kind VARCHAR, source VARCHAR,
    pipelines VARCHAR[], options JSON, threshold DOUBLE, not_run VARCHAR
);"""


def _row_tables(prefix: str) -> str:
    """The per-pair tables, their names prefixed (``second_test_``: the second test set's)."""
    return f"""
CREATE TABLE {prefix}registration (
    method VARCHAR NOT NULL, pipeline VARCHAR NOT NULL, pair VARCHAR NOT NULL, flight VARCHAR,
    ace DOUBLE NOT NULL, n_matches INTEGER, n_inliers INTEGER, failed BOOLEAN NOT NULL,
    reason VARCHAR, seconds_features DOUBLE, seconds_registration DOUBLE, seconds DOUBLE,
    {", ".join(f"{c} DOUBLE" for c in H_COLUMNS)},
    PRIMARY KEY (method, pipeline, pair)
);
CREATE TABLE {prefix}features (
    method VARCHAR NOT NULL, pair VARCHAR NOT NULL, flight VARCHAR, n_keypoints DOUBLE,
    repeatability DOUBLE, matching_score DOUBLE, mma DOUBLE, n_gt_source INTEGER NOT NULL,
    n_gt_target INTEGER NOT NULL, PRIMARY KEY (method, pair)
);
CREATE TABLE {prefix}matches (
    method VARCHAR NOT NULL, pair VARCHAR NOT NULL, distance DOUBLE, correct BOOLEAN NOT NULL,
    correct_source BOOLEAN NOT NULL, idx BIGINT NOT NULL
);"""


SECOND_TEST = "second_test_"  # the prefix of the second test set's tables
# Every table; the second test set's have the same columns and keys as methods, registration,
# features and matches (module docstring).
SCHEMA = (
    "\nCREATE TABLE runs (run VARCHAR PRIMARY KEY, created TIMESTAMP, git_rev VARCHAR, "
    "params JSON);"
    + _methods_table("methods")
    + """
CREATE TABLE variants (
    variant VARCHAR PRIMARY KEY, position INTEGER, init VARCHAR, corner DOUBLE,
    frobenius DOUBLE, transfer DOUBLE, descriptor DOUBLE, detector DOUBLE
);"""
    + _row_tables("")
    + _methods_table(f"{SECOND_TEST}methods")
    + _row_tables(SECOND_TEST)
    + "\n"
)


def _nan_to_null(column: str) -> str:
    return f"CASE WHEN isnan({column}) THEN NULL ELSE {column} END AS {column}"


# How each table selects from its CSV (read_csv aliased as ``f``).
_SELECT = {
    "registration": (
        "SELECT method, pipeline, pair, coalesce(flight, '') AS flight, "
        "CASE WHEN isnan(ace) THEN 'inf'::DOUBLE ELSE ace END AS ace, n_matches, n_inliers, "
        "failed OR NOT isfinite(ace) AS failed, coalesce(reason, '') AS reason, "
        "seconds_features, seconds_registration, "
        "seconds_features + seconds_registration AS seconds, "
        + ", ".join(_nan_to_null(c) for c in H_COLUMNS)
        + " FROM f"
    ),
    "features": (
        "SELECT method, pair, coalesce(flight, '') AS flight, "
        + ", ".join(
            _nan_to_null(c) for c in ("n_keypoints", "repeatability", "matching_score", "mma")
        )
        + ", n_gt_source, n_gt_target FROM f"
    ),
    "matches": (
        "SELECT method, pair, distance, correct, correct_source, "
        "row_number() OVER () - 1 AS idx FROM f"
    ),
}
CSV_FILES: dict[str, tuple[str, dict[str, str]]] = {
    "registration": ("registration.csv", REGISTRATION_CSV),
    "features": ("features.csv", FEATURES_CSV),
    "matches": ("matches.csv", MATCHES_CSV),
}


class ResultsError(UserError):
    """Result files or a results database that cannot be used; the message names the file."""


@dataclass(frozen=True)
class QueryResult:
    """The answer of a query: column names and rows (tuples of Python values)."""

    columns: list[str]
    rows: list[tuple]


def _sql_string(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def _check_header(path: Path, columns: Sequence[str]) -> None:
    if not path.is_file():
        raise ResultsError(f"{path}: result file not found (run its evaluate stage)")
    with path.open(newline="") as f:
        header = next(csv.reader(f), None)
    if header is None:
        raise ResultsError(f"{path}: empty file, expected the header {','.join(columns)}")
    if header != list(columns):
        missing = [c for c in columns if c not in header]
        extra = [c for c in header if c not in columns]
        raise ResultsError(
            f"{path}: malformed CSV header: expected {','.join(columns)}; "
            f"missing {missing or 'none'}, unexpected {extra or 'none'}"
            + ("" if missing or extra else " (order differs)")
        )


def _load_csv(
    con: duckdb.DuckDBPyConnection, table: str, path: Path, method: str, prefix: str = ""
) -> int:
    """Append one CSV of ``table``'s kind to table ``prefix + table``; returns the number of rows
    read. Errors name the file."""
    _, types = CSV_FILES[table]
    _check_header(path, list(types))
    spec = "{" + ", ".join(f"{_sql_string(k)}: {_sql_string(v)}" for k, v in types.items()) + "}"
    reader = (
        f"read_csv({_sql_string(str(path))}, header = true, auto_detect = false, delim = ',', "
        f"quote = '\"', escape = '\"', columns = {spec})"
    )
    try:
        con.execute(
            f"CREATE OR REPLACE TEMP TABLE staged AS WITH f AS (SELECT * FROM {reader}) "
            f"{_SELECT[table]}"
        )
        wrong = con.execute(
            "SELECT DISTINCT method FROM staged WHERE method <> ? ORDER BY method", [method]
        ).fetchall()
        if wrong:
            raise ResultsError(
                f"{path}: rows of method {[w[0] for w in wrong]} in the results of {method!r}"
            )
        con.execute(f"INSERT INTO {prefix}{table} SELECT * FROM staged")
        return con.execute("SELECT count(*) FROM staged").fetchone()[0]
    except duckdb.ConstraintException as err:
        raise ResultsError(f"{path}: duplicate or missing key values: {err}") from err
    except duckdb.Error as err:
        if is_write_refused(err):  # the database's disk, not the CSV: build_database says so
            raise
        raise ResultsError(f"{path}: malformed CSV: {err}") from err
    finally:
        con.execute("DROP TABLE IF EXISTS staged")


def _not_run(status: Path) -> str | None:
    """The reason in a method's ``method.json`` (written by the score stage), None if it ran."""
    if not status.is_file():
        raise ResultsError(f"{status}: method status not found (run the score stage)")
    try:
        data = json.loads(status.read_text())
    except json.JSONDecodeError as err:
        raise ResultsError(f"{status}: not valid JSON: {err}") from err
    reason = data.get("not_run") if isinstance(data, dict) else None
    return None if reason is None else str(reason)


def _insert_methods(
    con: duckdb.DuckDBPyConnection,
    params: Params,
    methods: Sequence[str],
    not_run: Mapping[str, str | None],
    table: str = "methods",
) -> None:
    specs = params.evaluate.methods
    for position, name in enumerate(m for m in specs if m in methods):
        spec = specs[name]
        threshold = None
        if spec.kind == "learned":
            threshold = float(spec.options.get("threshold") or DEFAULT_THRESHOLD)
        con.execute(
            f"INSERT INTO {table} VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [
                name, position, spec.kind, spec.source, list(spec.pipelines),
                json.dumps(spec.options), threshold, not_run.get(name),
            ],
        )  # fmt: skip


def run_id(git_rev: str, params_json: str) -> str:
    """A short, stable name of a run: sha256 of the revision and the params, 12 hex digits."""
    return hashlib.sha256(f"{git_rev}\n{params_json}".encode()).hexdigest()[:12]


def build_database(
    db_path: str | Path,
    result_dirs: Mapping[str, str | Path],
    params: Params,
    git_rev: str,
    views: str | Path,
    second_test_dirs: Mapping[str, str | Path] | None = None,
) -> dict[str, int]:
    """(Re)create the results database from the score stages' CSV files.

    The database is written to a temporary file next to ``db_path`` and moved over it at the
    end, so a rebuild replaces the old rows (never duplicates them) and a reader never sees a
    half-built file.

    Args:
        db_path: the DuckDB file to write (parent folders are created).
        result_dirs: method name -> folder with ``registration.csv``, ``features.csv``,
            ``matches.csv`` and ``method.json`` (as :func:`xspec.evaluation.score.write_rows`
            writes them; ``method.json`` with ``not_run`` marks the method "not run", and its
            CSV files must then hold no rows). Every name must be in ``params.evaluate.methods``.
        params: the validated params the rows were produced with (stored as JSON in ``runs``).
        git_rev: the revision of the code, stored in ``runs``.
        views: the SQL file of the views (``reports/sql/views.sql``).
        second_test_dirs: the same for the second test set (the ``second_test_score`` stage's
            folders), loaded into the ``second_test_*`` tables; every name must be in
            ``params.second_test.methods``. None: those tables stay empty.

    Returns:
        Rows per table, e.g. ``{"registration": 96, "features": 48, "matches": 7072, ...,
        "second_test_registration": 96, ...}``.

    Raises:
        ResultsError: an unknown method, a missing or malformed CSV, status or views file
            (named), or rows that contradict a "not run" status.
    """
    db_path = Path(db_path)
    unknown = sorted(set(result_dirs) - set(params.evaluate.methods))
    if unknown:
        raise ResultsError(
            f"results of {unknown} given, but evaluate.methods has no such method "
            f"(it has {sorted(params.evaluate.methods)})"
        )
    second_test_dirs = dict(second_test_dirs or {})
    unknown = sorted(set(second_test_dirs) - set(params.second_test.methods))
    if unknown:
        raise ResultsError(
            f"second test results of {unknown} given, but second_test.methods has no such method "
            f"(it has {list(params.second_test.methods)})"
        )
    not_run = {m: _not_run(Path(folder) / "method.json") for m, folder in result_dirs.items()}
    second_not_run = {
        m: _not_run(Path(folder) / "method.json") for m, folder in second_test_dirs.items()
    }
    views = Path(views)
    if not views.is_file():
        raise ResultsError(f"{views}: the views' SQL file is missing")
    views_sql = views.read_text()
    with atomic_path(db_path) as tmp:
        tmp.unlink()  # DuckDB creates its own file
        try:
            con = duckdb.connect(str(tmp))
            try:
                counts = _fill(con, result_dirs, params, git_rev, not_run)
                counts |= _fill_second_test(con, second_test_dirs, params, second_not_run)
                try:
                    con.execute(views_sql)
                except duckdb.Error as err:
                    if is_write_refused(err):
                        raise
                    raise ResultsError(f"{views}: {err}") from err
            finally:
                con.close()
        except duckdb.Error as err:
            if is_write_refused(err):
                raise WriteError(f"cannot write {db_path}: {refused_reason(err)}") from err
            raise
    return counts


def _fill(
    con: duckdb.DuckDBPyConnection,
    result_dirs: Mapping[str, str | Path],
    params: Params,
    git_rev: str,
    not_run: Mapping[str, str | None],
) -> dict[str, int]:
    con.execute(SCHEMA)
    params_json = json.dumps(params.model_dump(mode="json"), sort_keys=True)
    con.execute(
        "INSERT INTO runs VALUES (?, ?, ?, ?)",
        [
            run_id(git_rev, params_json),
            datetime.now(timezone.utc).replace(tzinfo=None),
            git_rev,
            params_json,
        ],
    )
    _insert_methods(con, params, list(result_dirs), not_run)
    for position, (name, v) in enumerate(params.finetune.variants.items()):
        w = v.loss
        con.execute(
            "INSERT INTO variants VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [name, position, v.init, w.corner, w.frobenius, w.transfer, w.descriptor, w.detector],
        )
    _load_rows(con, result_dirs, not_run)
    tables = ("registration", "features", "matches", "methods", "variants", "runs")
    return {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in tables}


def _fill_second_test(
    con: duckdb.DuckDBPyConnection,
    result_dirs: Mapping[str, str | Path],
    params: Params,
    not_run: Mapping[str, str | None],
) -> dict[str, int]:
    _insert_methods(con, params, list(result_dirs), not_run, f"{SECOND_TEST}methods")
    _load_rows(con, result_dirs, not_run, SECOND_TEST)
    tables = [f"{SECOND_TEST}{t}" for t in ("registration", "features", "matches", "methods")]
    return {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in tables}


def _load_rows(
    con: duckdb.DuckDBPyConnection,
    result_dirs: Mapping[str, str | Path],
    not_run: Mapping[str, str | None],
    prefix: str = "",
) -> None:
    for method, folder in result_dirs.items():
        n = {
            t: _load_csv(con, t, Path(folder) / f, method, prefix)
            for t, (f, _) in CSV_FILES.items()
        }
        if not_run[method] is not None and any(n.values()):
            raise ResultsError(
                f"{folder}: {method} is marked not run ({not_run[method]}) but has result rows"
            )


# A reader's connection can reach nothing but the database: no file or network access
# (COPY ... TO, read_csv, read_text, glob, ATTACH, httpfs), no extension installed or loaded,
# and no query can switch any of it back on.
SANDBOX = {
    "enable_external_access": False,
    "autoload_known_extensions": False,
    "autoinstall_known_extensions": False,
    "lock_configuration": True,
}


def open_database(db_path: str | Path) -> duckdb.DuckDBPyConnection:
    """A read-only, sandboxed (:data:`SANDBOX`) connection to a results database.

    Raises:
        ResultsError: the file does not exist or is not a DuckDB database.
    """
    db_path = Path(db_path)
    if not db_path.is_file():
        raise ResultsError(
            f"{db_path}: no results database (build it with `dvc repro report`, or give --db)"
        )
    try:
        return duckdb.connect(str(db_path), read_only=True, config=SANDBOX)
    except duckdb.Error as err:
        raise ResultsError(f"{db_path}: not a readable DuckDB database: {err}") from err


def query(
    con: duckdb.DuckDBPyConnection, sql: str, params: Sequence[Any] | None = None
) -> QueryResult:
    """Run SQL and fetch everything.

    Raises:
        ResultsError: DuckDB rejected the query (its message is kept).
    """
    try:
        cursor = con.execute(sql, params) if params else con.execute(sql)
        if cursor.description is None:
            return QueryResult([], [])
        columns = [d[0] for d in cursor.description]
        return QueryResult(columns, cursor.fetchall())
    except duckdb.Error as err:
        raise ResultsError(f"query failed: {err}") from err
