"""Every DVC experiment's per-pair results in one DuckDB file (``xspec experiments collect``).

An ablation is a set of DVC experiments (``dvc exp run --queue -S 'key=v1,v2'``, then
``dvc queue start`` or ``dvc exp run --run-all``), each a git commit under ``refs/exps``. This
module lists them with ``dvc exp show --json`` and reads each one's results from its commit,
never checking anything out:

- the rows come from the experiment's committed ``reports/results.duckdb`` (``git show
  <rev>:reports/results.duckdb``). The ``report`` stage writes it with ``cache: false``, so it is
  a git blob of the experiment commit: it is there wherever the experiment ref is (after ``dvc
  exp pull`` or a plain ``git fetch`` of ``refs/exps``), with no DVC cache or remote, and it
  holds exactly the rows, ``methods`` and ``runs`` the report stage built (the CSV files of
  ``results/score`` live only in the DVC cache, which may be garbage-collected or never pulled,
  and rebuilding from them would need that rev's code). The blob is checked against the md5 that
  rev's ``dvc.lock`` records for it: a database that is not the one the pipeline recorded is
  "stale", and its rows are not loaded;
- the params come from ``dvc exp show`` (the experiment's ``params.yaml``), flattened to one
  column per key.

The database (tables, one row per ...):

- ``experiments``: experiment (and the workspace, ``experiment = 'workspace'``):
  ``experiment`` (DVC's name), ``rev`` (its commit; ``workspace`` for the workspace),
  ``baseline`` (the commit it was run on), ``baseline_name`` (its branch, if any), ``created``
  (TIMESTAMP, UTC, DVC's commit time; the report's time for the workspace), ``state``
  (``success``, ``failed``, ``queued``, ``running``), ``loaded`` (BOOLEAN: its rows are in the
  tables), ``reason`` (why not, NULL when loaded), ``lacking`` (the columns, ``table.column``,
  that an older database did not have and that are NULL in its rows, and the optional tables
  it did not have, by name; '' for none),
  ``changed`` (the params keys that differ from the baseline commit's, ``key=value`` joined by
  ``, ``; '' for none), then every params key as a
  column named by its dotted path (e.g. ``"finetune.variants.transfer.loss.transfer"``; lists
  and mappings as JSON text).
- ``params``: experiment × params key: ``experiment, key, value`` (JSON text), ``number``
  (DOUBLE when the value is a number, else NULL): a GROUP BY over any key without naming its
  column.
- ``registration``, ``features``, ``matches``, ``methods``, ``runs``, the second test set's
  ``second_test_registration``, ``second_test_features``, ``second_test_matches``,
  ``second_test_methods``, and ``variants``: the tables of ``results.duckdb``
  (:mod:`xspec.evaluation.results`, same columns), each preceded by ``experiment`` and
  ``rev``. A database that predates the last five tables loads without them (``lacking``
  names them).
- ``method_features``, ``method_success``, ``second_test_success`` and ``ablation``: the views
  of that name of the project's ``reports/sql/views.sql`` (their one definition, which the
  report stage creates in ``results.duckdb``), computed on each loaded experiment's rows and
  stored as tables (``experiment`` first; ``eps`` from each experiment's own run).

Collecting twice gives the same content (rows in a fixed order, nothing time-dependent added);
the file is written to a temporary name and moved into place (:func:`xspec.atomic.atomic_path`:
a full disk leaves the earlier file as it was, and nothing partial). One collect at a time
writes a given file: the others wait for its lock (``.<name>.lock`` beside it).

The experiments' params and databases are data, not code: every SQL name built from them goes
through :func:`quote_ident`, and the connection that builds the database is sandboxed as a
reader's is (:data:`xspec.evaluation.results.SANDBOX`), reaching no file but the scratch folder
that holds the database being copied.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import hashlib
import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import duckdb
import yaml

from xspec.atomic import WriteError, atomic_path, is_write_refused, refused_reason, write_error
from xspec.errors import UserError
from xspec.evaluation.results import SANDBOX, SCHEMA, SECOND_TEST
from xspec.params import read_yaml, validate_params

DB = "reports/results.duckdb"
LOCK = "dvc.lock"
WORKSPACE = "workspace"
REQUIRED = ("registration", "features", "matches", "methods", "runs")
# Tables of later databases (the second test set's, with the first's names prefixed, and
# variants): an experiment whose database predates one loads without it (its name in
# ``lacking``; its views then see it empty).
OPTIONAL = tuple(SECOND_TEST + t for t in REQUIRED[:4]) + ("variants",)
TABLES = REQUIRED + OPTIONAL

VIEWS_SQL = "reports/sql/views.sql"
# The views of VIEWS_SQL this database holds per experiment (test_set_success is the union of
# the two success views).
VIEWS = ("method_features", "method_success", "second_test_success", "ablation")
SCRATCH = "per_experiment"  # the schema VIEWS_SQL runs in while the database is built
# The experiments table's own columns, before one column per params key.
EXPERIMENT_COLUMNS = ("experiment", "rev", "baseline", "baseline_name", "created", "state",
                      "loaded", "reason", "lacking", "changed")  # fmt: skip
LOCK_WAIT = 300.0  # seconds a collect waits for another one writing the same file


class ExperimentsError(UserError):
    """DVC or git could not list or read the experiments; the message says which and why."""


@dataclass
class Experiment:
    """One experiment of ``dvc exp show`` (or the workspace)."""

    name: str
    rev: str
    baseline: str
    baseline_name: str | None
    created: datetime | None
    state: str
    params: dict[str, Any]
    baseline_params: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


def _git(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, check=False)


def git_blob(root: Path, rev: str, path: str) -> bytes | None:
    """``path`` as committed in ``rev`` (None when the commit has no such file)."""
    out = _git(root, "show", f"{rev}:{path}")
    return out.stdout if out.returncode == 0 else None


def _params_of(data: Mapping[str, Any] | None) -> dict[str, Any]:
    """Params of an exp show entry: params.yaml's keys as they are, other files' as file:key."""
    files = (data or {}).get("params") or {}
    out: dict[str, Any] = {}
    for name in sorted(files):
        values = (files[name] or {}).get("data") or {}
        if name == "params.yaml":
            out.update(values)
        else:
            out[name] = values
    return out


def _timestamp(data: Mapping[str, Any] | None) -> datetime | None:
    value = (data or {}).get("timestamp")
    if not value:
        return None
    stamp = datetime.fromisoformat(value)
    if stamp.tzinfo is not None:
        stamp = stamp.astimezone(timezone.utc).replace(tzinfo=None)
    return stamp


def parse_exp_show(entries: Sequence[Mapping[str, Any]], head: str) -> list[Experiment]:
    """The experiments (and the workspace) of ``dvc exp show --json`` output.

    Args:
        entries: the parsed JSON: a list of baseline states (``rev``, ``name``, ``data``,
            ``experiments``: ranges of ``revs`` with an ``executor``), ``rev: workspace`` first.
        head: the commit the workspace is at (its baseline).
    """
    baselines = {e["rev"]: e for e in entries if e.get("rev") != WORKSPACE}
    found: list[Experiment] = []
    for entry in entries:
        if entry.get("rev") == WORKSPACE:
            base = baselines.get(head, {})
            found.append(
                Experiment(
                    WORKSPACE,
                    WORKSPACE,
                    head,
                    base.get("name"),
                    None,
                    "success",
                    _params_of(entry.get("data")),
                    _params_of(base.get("data")),
                    (entry.get("error") or {}).get("msg"),
                )  # fmt: skip
            )
            continue
        for exp_range in entry.get("experiments") or []:
            revs = exp_range.get("revs") or []
            if not revs:
                continue
            tip = revs[0]
            executor = exp_range.get("executor") or {}
            name = exp_range.get("name") or tip.get("name") or tip["rev"][:7]
            found.append(
                Experiment(
                    name,
                    tip["rev"],
                    entry["rev"],
                    entry.get("name"),
                    _timestamp(tip.get("data")),
                    executor.get("state") or "success",
                    _params_of(tip.get("data")),
                    _params_of(entry.get("data")),
                    (tip.get("error") or {}).get("msg"),
                )  # fmt: skip
            )
    return found


def list_experiments(root: str | Path, all_commits: bool = False) -> list[Experiment]:
    """Every experiment ``dvc exp show --json`` lists (of HEAD's baseline, or of every commit
    with ``all_commits``), and the workspace, in a fixed order (workspace first, then by
    baseline, creation time and name)."""
    root = Path(root)
    head = _git(root, "rev-parse", "HEAD")
    if head.returncode != 0:
        raise ExperimentsError(f"{root}: not a git repository with a commit (DVC experiments "
                               "need one)")  # fmt: skip
    cmd = [sys.executable, "-m", "dvc", "exp", "show", "--json"]
    if all_commits:
        cmd.append("--all-commits")
    env = dict(os.environ, DVC_NO_ANALYTICS="1")
    out = subprocess.run(cmd, cwd=root, capture_output=True, text=True, check=False, env=env)
    if out.returncode != 0:
        raise ExperimentsError(f"`dvc exp show --json` failed in {root}: {out.stderr.strip()}")
    try:
        entries = json.loads(out.stdout)
    except json.JSONDecodeError as err:
        raise ExperimentsError(f"`dvc exp show --json`: not JSON ({err})") from err
    found = parse_exp_show(entries, head.stdout.decode().strip())
    order = {e["rev"]: i for i, e in enumerate(entries)}
    found.sort(
        key=lambda x: (
            x.name != WORKSPACE,
            order.get(x.baseline, 0),
            x.created or datetime.min,
            x.name,
        )
    )
    return found


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings to dotted keys (``{"a": {"b": 1}}`` -> ``{"a.b": 1}``); lists stay."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _column_type(values: Sequence[Any]) -> str:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return "BOOLEAN"
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return "BIGINT"
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return "DOUBLE"
    return "VARCHAR"


def _cell(value: Any, kind: str) -> Any:
    if value is None or kind != "VARCHAR":
        return value
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def _changed(params: Mapping[str, Any], baseline: Mapping[str, Any]) -> str:
    if not baseline:
        return ""
    ours, theirs = flatten(params), flatten(baseline)
    keys = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
    return ", ".join(f"{k}={json.dumps(ours.get(k))}" for k in keys)


def _lock_md5(lock: bytes | None, path: str) -> str | None:
    """The md5 ``dvc.lock`` records for the output ``path`` (None when it records none)."""
    if lock is None:
        return None
    try:
        stages = (yaml.safe_load(lock) or {}).get("stages") or {}
    except yaml.YAMLError:
        return None
    for stage in stages.values():
        for out in (stage or {}).get("outs") or []:
            if out.get("path") == path:
                return out.get("md5")
    return None


def _results_of(root: Path, exp: Experiment) -> tuple[bytes | None, str | None]:
    """(the experiment's results database, None) or (None, why it has none)."""
    if exp.state != "success":
        detail = f": {exp.error}" if exp.error else ""
        hint = " (see `dvc queue logs " + exp.name + "`)" if exp.state == "failed" else ""
        return None, f"experiment {exp.state}{detail}{hint}"
    if exp.name == WORKSPACE:
        db_path, lock_path = root / DB, root / LOCK
        blob = db_path.read_bytes() if db_path.is_file() else None
        lock = lock_path.read_bytes() if lock_path.is_file() else None
        where = "the workspace"
    else:
        blob, lock = git_blob(root, exp.rev, DB), git_blob(root, exp.rev, LOCK)
        where = f"commit {exp.rev[:7]}"
    if blob is None:
        return None, f"no {DB} in {where} (its report stage did not run, or predates it)"
    recorded = _lock_md5(lock, DB)
    if recorded is None:
        return None, f"{where}: {LOCK} records no {DB} (its report stage never completed)"
    if hashlib.md5(blob).hexdigest() != recorded:
        return None, f"{where}: {DB} is not the one {LOCK} records (stale; run `dvc repro`)"
    return blob, None


def quote_ident(name: str) -> str:
    """``name`` as one SQL identifier, whatever it holds (double quotes doubled): the one way
    this module puts a name that comes from data (a params key, a database name) in SQL."""
    return '"' + name.replace('"', '""') + '"'


def _quote_string(value: str) -> str:
    """``value`` as one SQL string literal (single quotes doubled)."""
    return "'" + value.replace("'", "''") + "'"


def check_params_keys(
    keys: Sequence[str], flat: Sequence[Mapping[str, Any]], names: Sequence[str]
) -> None:
    """Each params key can be its own column of ``experiments``: not empty, no NUL, and no two
    keys (nor a key and one of :data:`EXPERIMENT_COLUMNS`) that differ only in case, as DuckDB
    compares column names (e.g. variants ``base`` and ``Base``).

    Raises:
        ExperimentsError: naming both keys and an experiment that has the second.
    """
    taken = {c.lower(): c for c in EXPERIMENT_COLUMNS}
    for key in keys:
        where = next(n for n, f in zip(names, flat, strict=True) if key in f)
        if not key.strip() or "\x00" in key:
            raise ExperimentsError(
                f"experiment {where}: params key {key!r} cannot be a column name (blank, or "
                "holds a NUL)"
            )
        other = taken.setdefault(key.lower(), key)
        if other != key:
            what = "the column" if other in EXPERIMENT_COLUMNS else "params key"
            raise ExperimentsError(
                f"experiment {where}: params key {key!r} and {what} {other!r} differ only in "
                "case, and DuckDB's column names do not: rename one (e.g. the variant)"
            )


def _connect(path: Path, scratch: Path) -> duckdb.DuckDBPyConnection:
    """A connection creating the database ``path``, sandboxed (:data:`SANDBOX`): it reaches no
    file but ``path`` and those in the folder ``scratch`` (the experiment's database to copy,
    and DuckDB's spill files)."""
    con = duckdb.connect(str(path))
    try:
        con.execute(f"SET temp_directory = {_quote_string(str(scratch / 'spill'))}")
        con.execute("SET allowed_directories = ?", [[f"{scratch}/"]])
        for key, value in SANDBOX.items():  # lock_configuration last: nothing changes after it
            con.execute(f"SET {key} = ?", [value])
    except BaseException:
        con.close()
        raise
    return con


def _lock_holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        return str(int(os.pread(fd, 32, 0).decode().strip()))
    return "unknown"


@contextlib.contextmanager
def _write_lock(out: Path, wait: float) -> Iterator[None]:
    """Hold the lock on writing ``out`` (``flock`` of ``.<name>.lock`` beside it, holding the
    holder's pid), waiting up to ``wait`` seconds for another collect to release it.

    Raises:
        ExperimentsError: another collect still holds it after ``wait`` seconds (names its pid).
        WriteError: the lock file cannot be created.
    """
    lock = out.with_name(f".{out.name}.lock")
    deadline, noted = time.monotonic() + wait, False
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise write_error(lock, err) from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _lock_holder(fd)
            os.close(fd)
            if not time.monotonic() < deadline:  # (a NaN wait waits not at all)
                raise ExperimentsError(
                    f"{out} is being written by another collect (pid {holder}); still after "
                    f"{wait:g} s, so try again when it ends"
                ) from None
            if not noted:
                print(f"note: waiting for the collect (pid {holder}) writing {out}",
                      file=sys.stderr)  # fmt: skip
                noted = True
            time.sleep(0.1)
            continue
        try:  # the holder before us removed the file: ours is a stale one, lock the new one
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        with contextlib.suppress(OSError):  # the pid only informs the waiters
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()  # before the release, so that no one locks the file once removed
        os.close(fd)


def _create_tables(con: duckdb.DuckDBPyConnection, params_columns: Mapping[str, str]) -> None:
    """Empty tables: the results tables' columns (from ``SCHEMA``) with experiment and rev."""
    own = con.execute("SELECT current_database()").fetchone()[0]
    con.execute("ATTACH ':memory:' AS template")
    con.execute("USE template")
    con.execute(SCHEMA)
    con.execute(f"USE {quote_ident(own)}")
    for table in TABLES:
        con.execute(
            f"CREATE TABLE {table} AS SELECT ''::VARCHAR AS experiment, ''::VARCHAR AS rev, * "
            f"FROM template.{table} LIMIT 0"
        )
    con.execute("DETACH template")
    extra = "".join(f", {quote_ident(k)} {t}" for k, t in params_columns.items())
    con.execute(
        "CREATE TABLE experiments (experiment VARCHAR PRIMARY KEY, rev VARCHAR, baseline VARCHAR,"
        " baseline_name VARCHAR, created TIMESTAMP, state VARCHAR, loaded BOOLEAN,"
        f" reason VARCHAR, lacking VARCHAR, changed VARCHAR{extra})"
    )
    con.execute("CREATE TABLE params (experiment VARCHAR, key VARCHAR, value VARCHAR, "
                "number DOUBLE)")  # fmt: skip


def _unique_names(found: Sequence[Experiment]) -> list[str]:
    names, seen = [], set()
    for exp in found:
        name = exp.name if exp.name not in seen else f"{exp.name}@{exp.rev[:7]}"
        seen.add(name)
        names.append(name)
    return names


def _columns(con: duckdb.DuckDBPyConnection, catalog: str, table: str) -> list[str]:
    return [
        r[0]
        for r in con.execute(
            "SELECT column_name FROM information_schema.columns WHERE table_catalog = ? "
            "AND table_name = ? ORDER BY ordinal_position",
            [catalog, table],
        ).fetchall()
    ]


def _load(
    con: duckdb.DuckDBPyConnection, name: str, rev: str, blob: bytes, tmp: Path
) -> tuple[str, str]:
    """Copy one experiment's rows; returns (why they could not be read or '', the columns, or
    the optional tables, its older database lacks (NULL or empty here), or '')."""
    path = tmp / "experiment.duckdb"
    try:
        path.write_bytes(blob)
    except OSError as err:
        path.unlink(missing_ok=True)
        raise write_error(path, err) from err
    try:
        con.execute(f"ATTACH {_quote_string(str(path))} AS src (READ_ONLY)")
    except duckdb.Error as err:
        path.unlink()
        if is_write_refused(err):
            raise
        return f"{DB} of {rev[:7]} is not a readable DuckDB database: {err}", ""
    own = con.execute("SELECT current_database()").fetchone()[0]
    lacking, present = [], []
    for table in TABLES:
        theirs = set(_columns(con, "src", table))
        if not theirs and table in OPTIONAL:
            lacking.append(table)
            continue
        present.append(table)
        lacking += [f"{table}.{c}" for c in _columns(con, own, table)[2:] if c not in theirs]
    try:
        con.execute("BEGIN")
        for table in present:
            con.execute(
                f"INSERT INTO {table} BY NAME SELECT ? AS experiment, ? AS rev, * FROM src.{table}",
                [name, rev],
            )
        con.execute("COMMIT")
        return "", ", ".join(lacking)
    except duckdb.Error as err:
        with contextlib.suppress(duckdb.TransactionException):  # a failed COMMIT rolled back
            con.execute("ROLLBACK")
        if is_write_refused(err):
            raise
        return f"{DB} of {rev[:7]} does not have the results tables' columns: {err}", ""
    finally:
        con.execute("DETACH src")
        path.unlink()


def _create_views(
    con: duckdb.DuckDBPyConnection, views_sql: str, views: Path, experiments: Sequence[str]
) -> None:
    """The tables :data:`VIEWS`: those views of ``views_sql`` on each of ``experiments``' rows,
    ``experiment`` first.

    ``views_sql`` runs once, in the schema :data:`SCRATCH`, where each collected table is a view
    of the rows of the one experiment named in ``SCRATCH.current`` and every other table of
    ``SCHEMA`` is empty (DuckDB resolves a view's table names in the view's own schema).
    """
    own = con.execute("SELECT current_database()").fetchone()[0]
    con.execute(f"CREATE SCHEMA {SCRATCH}")
    con.execute(f"USE {quote_ident(own)}.{SCRATCH}")
    con.execute(SCHEMA)
    con.execute("CREATE TABLE current (experiment VARCHAR)")
    for table in TABLES:
        con.execute(f"DROP TABLE {table}")
        con.execute(
            f"CREATE VIEW {table} AS SELECT * EXCLUDE (experiment, rev) FROM "
            f"{quote_ident(own)}.main.{table} WHERE experiment = (SELECT experiment FROM current)"
        )
    try:
        con.execute(views_sql)
    except duckdb.Error as err:
        if is_write_refused(err):
            raise
        raise ExperimentsError(f"{views}: {err}") from err
    con.execute(f"USE {quote_ident(own)}.main")
    for view in VIEWS:
        con.execute(
            f"CREATE TABLE {view} AS SELECT ''::VARCHAR AS experiment, * FROM {SCRATCH}.{view} "
            "LIMIT 0"
        )
    for name in experiments:
        con.execute(f"DELETE FROM {SCRATCH}.current")
        con.execute(f"INSERT INTO {SCRATCH}.current VALUES (?)", [name])
        for view in VIEWS:
            con.execute(
                f"INSERT INTO {view} SELECT ? AS experiment, * FROM {SCRATCH}.{view} ORDER BY ALL",
                [name],
            )
    con.execute(f"DROP SCHEMA {SCRATCH} CASCADE")


def _write(
    path: Path,
    scratch: Path,
    root: Path,
    found: Sequence[Experiment],
    names: Sequence[str],
    flat: Sequence[Mapping[str, Any]],
    columns: Mapping[str, str],
    views_sql: str,
    views: Path,
) -> list[tuple[str, bool, str | None]]:
    """Create the experiments database at ``path`` (the body of :func:`collect`)."""
    summary, param_rows = [], []
    con = _connect(path, scratch)
    try:
        _create_tables(con, columns)
        for name, exp, params in zip(names, found, flat, strict=True):
            blob, reason = _results_of(root, exp)
            lacking = ""
            if blob is not None:
                reason, lacking = _load(con, name, exp.rev, blob, scratch)
                reason = reason or None
            created = exp.created
            if created is None and reason is None:
                created = con.execute(
                    "SELECT max(created) FROM runs WHERE experiment = ?", [name]
                ).fetchone()[0]
            values = [_cell(params.get(k), t) for k, t in columns.items()]
            con.execute(
                "INSERT INTO experiments VALUES "
                f"({', '.join(['?'] * (len(EXPERIMENT_COLUMNS) + len(columns)))})",
                [
                    name, exp.rev, exp.baseline, exp.baseline_name, created, exp.state,
                    reason is None, reason, lacking, _changed(exp.params, exp.baseline_params),
                    *values,
                ],
            )  # fmt: skip
            for k in columns:
                if k in params:
                    v = params[k]
                    number = isinstance(v, (int, float)) and not isinstance(v, bool)
                    param_rows.append(
                        {"experiment": name, "key": k, "value": json.dumps(v, sort_keys=True),
                         "number": float(v) if number else None}
                    )  # fmt: skip
            summary.append((name, reason is None, reason))
        if param_rows:  # one statement: executemany is slow in DuckDB
            con.execute(
                "INSERT INTO params SELECT unnest(p, recursive := true) FROM (SELECT "
                "?::STRUCT(experiment VARCHAR, key VARCHAR, value VARCHAR, number DOUBLE)[]"
                " AS p)",
                [param_rows],
            )
        _create_views(con, views_sql, views, [s[0] for s in summary if s[1]])
    finally:
        con.close()
    return summary


def collect(
    root: str | Path,
    out: str | Path = "reports/experiments.duckdb",
    experiments: Sequence[Experiment] | None = None,
    all_commits: bool = False,
    views: str | Path = VIEWS_SQL,
    wait: float = LOCK_WAIT,
) -> list[tuple[str, bool, str | None]]:
    """Write the experiments database (module docstring) of the DVC project at ``root``.

    Args:
        root: the project (a git repository with DVC).
        out: the DuckDB file to (re)create, relative to ``root`` unless absolute.
        experiments: the experiments to read (default: :func:`list_experiments`).
        all_commits: list the experiments of every commit, not only HEAD's.
        views: the SQL file of the views, as the report stage reads it, relative to ``root``
            unless absolute.
        wait: seconds to wait for another collect writing ``out`` to finish.

    Returns:
        (experiment, loaded, reason) of every experiment, in the database's order.

    Raises:
        ExperimentsError: DVC or git failed, the views' file is missing or fails, a params key
            cannot be a column (:func:`check_params_keys`), or another collect still writes
            ``out`` after ``wait`` seconds.
        WriteError: ``out`` could not be written (the disk full, ...); it is as it was, and
            nothing partial is left beside it.
    """
    root = Path(root)
    out = Path(out) if Path(out).is_absolute() else root / out
    views = Path(views) if Path(views).is_absolute() else root / views
    if not views.is_file():
        raise ExperimentsError(f"{views}: the views' SQL file is missing")
    views_sql = views.read_text()
    found = list(experiments) if experiments is not None else list_experiments(root, all_commits)
    names = _unique_names(found)
    flat = [flatten(e.params) for e in found]
    keys = sorted({k for f in flat for k in f})
    check_params_keys(keys, flat, names)
    columns = {k: _column_type([f.get(k) for f in flat]) for k in keys}
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise write_error(out, err) from err
    with _write_lock(out, wait), tempfile.TemporaryDirectory() as scratch:
        try:
            with atomic_path(out) as tmp_db:
                tmp_db.unlink()  # DuckDB creates its own file
                args = (root, found, names, flat, columns, views_sql, views)
                summary = _write(tmp_db, Path(scratch).resolve(), *args)
        except duckdb.Error as err:
            if is_write_refused(err):
                raise WriteError(f"cannot write {out}: {refused_reason(err)}") from err
            raise
    return summary


LOSS_WEIGHTS = ("transfer", "corner", "frobenius", "descriptor", "detector")


def _sweep_value(key: str, text: str) -> float:
    """One value of a sweep: a finite number >= 0 (as YAML 1.2 and DVC read it: no ``_``);
    UserError naming the key and the value otherwise."""
    try:
        value = float(text) if "_" not in text else math.nan
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise UserError(f"{key} = {text!r}: give finite numbers >= 0, separated by commas")
    return value


def _check_grid(
    params: Mapping[str, Any], variant: str, axes: Mapping[str, Sequence[float]], path: Path
) -> None:
    """Validate the params file each point of the grid would give (:func:`validate_params`).

    Raises:
        UserError: the first point whose params file is not valid, and why.
    """
    for point in itertools.product(*axes.values()):
        trial = copy.deepcopy(dict(params))
        variants = trial["finetune"]["variants"]
        spec = variants[variant] = dict(variants[variant] or {})
        spec["loss"] = {**(spec.get("loss") or {}), **dict(zip(axes, point, strict=True))}
        try:
            validate_params(trial, path)
        except UserError as err:
            where = ", ".join(f"{w}={v:g}" for w, v in zip(axes, point, strict=True))
            raise UserError(f"sweep point {where}: {err}") from None


def sweep_commands(
    root: str | Path,
    variant: str,
    grid: Mapping[str, str],
    name: str | None = None,
    jobs: int = 1,
) -> tuple[list[str], list[str]]:
    """The two DVC commands of a grid over one fine-tuning variant's loss weights.

    The first queues one experiment per point of the grid (``dvc exp run --queue -S
    'finetune.variants.<variant>.loss.<weight>=v1,v2,...'``, DVC's own grid: the product over
    the weights given); the second runs the queue (``dvc exp run --run-all``). Queued
    experiments run in temporary copies of the project, which hold what git and the DVC cache
    hold: the persistent training checkpoints (``models/*/*.ckpt``, ``persist: true, cache:
    false``, git-ignored) are not there, DVC would count them as deleted outputs and pretrain
    again. So every checkpoint of the workspace is copied in (``-C``); then each experiment
    reruns ``finetune@<variant>`` and what reads its network (``predict@<variant>``, ``score``,
    ``report``), never pretraining.

    Args:
        root: the project.
        variant: a key of ``finetune.variants`` in ``root/params.yaml``.
        grid: weight (one of :data:`LOSS_WEIGHTS`) -> comma-separated values, e.g. "0.5,1,2".
        name: experiment name prefix (DVC names them ``<name>-1``, ``<name>-2``, ...).
        jobs: experiments run at a time.

    Raises:
        UserError: an unknown variant or weight, a value that is not a finite number >= 0, or
            a point of the grid whose params file would not be valid (:mod:`xspec.params`):
            all checked before anything is queued.
    """
    root = Path(root)
    params = read_yaml(root / "params.yaml")  # as load_params reads it, and DVC (YAML 1.2)
    variants = ((params if isinstance(params, dict) else {}).get("finetune") or {}).get(
        "variants"
    ) or {}  # fmt: skip
    if variant not in variants:
        raise UserError(f"no finetune.variants.{variant} (variants: {', '.join(variants)})")
    if not grid:
        raise UserError(f"no weight to sweep; give WEIGHT=v1,v2 with WEIGHT of {LOSS_WEIGHTS}")
    overrides, axes = [], {}
    for weight, values in grid.items():
        if weight not in LOSS_WEIGHTS:
            raise UserError(f"{weight}: not a loss weight; one of {', '.join(LOSS_WEIGHTS)}")
        key = f"finetune.variants.{variant}.loss.{weight}"
        items = [v.strip() for v in values.split(",")]
        axes[weight] = [_sweep_value(key, v) for v in items]
        overrides += ["-S", f"{key}={','.join(items)}"]
    _check_grid(params, variant, axes, root / "params.yaml")
    return _queue_commands(root, overrides, name, jobs)


def _queue_commands(
    root: Path, overrides: list[str], name: str | None, jobs: int
) -> tuple[list[str], list[str]]:
    """``dvc exp run --queue`` with every training checkpoint copied in (``-C``) and the
    ``-S`` overrides, and the command that runs the queue.

    Raises:
        UserError: a checkpoint folder git does not hold (the queued clone would lack it).
    """
    copies = sorted(p.relative_to(root).as_posix() for p in root.glob("models/*/*.ckpt"))
    for folder in sorted({str(Path(c).parent) for c in copies}):
        if not _git(root, "ls-files", "--", folder).stdout.strip():
            # DVC copies -C paths into a clone of the commit, where the folder must exist
            raise UserError(
                f"{folder}/ has no file in git: commit the study's state first (`git add -A && "
                "git commit -m study` after `dvc repro`), experiments are queued on a commit"
            )
    dvc = [sys.executable, "-m", "dvc", "exp", "run"]
    queue = [*dvc, "--queue", *(["-n", name] if name else [])]
    queue += [x for path in copies for x in ("-C", path)] + overrides
    return queue, [*dvc, "--run-all", "-j", str(jobs)]


def seeds_commands(
    root: str | Path, seeds: str, name: str | None = None, jobs: int = 1
) -> tuple[list[str], list[str]]:
    """The two DVC commands that train every fine-tuning variant again with other seeds.

    One experiment per seed (``-S finetune.train.seed=s1,s2,...``), queued with the training
    checkpoints copied in (as :func:`sweep_commands`); each reruns every ``finetune@`` stage
    and what reads its networks, never pretraining. ``xspec experiments collect`` then
    ``xspec experiments trainings`` pool them with the workspace's training.

    Args:
        root: the project.
        seeds: comma-separated integers >= 0, none of them the workspace's own
            ``finetune.train.seed`` (that training is the workspace).
        name: experiment name prefix.
        jobs: experiments run at a time.

    Raises:
        UserError: a seed that is not an integer >= 0, a repeated seed, or the workspace's.
    """
    root = Path(root)
    params = read_yaml(root / "params.yaml")
    train = ((params if isinstance(params, dict) else {}).get("finetune") or {}).get("train")
    own = (train or {}).get("seed", 0)
    items = [v.strip() for v in seeds.split(",")]
    if not all(v.isdigit() for v in items):
        raise UserError(f"finetune.train.seed = {seeds!r}: give integers >= 0, separated by commas")
    values = [int(v) for v in items]
    if len(set(values)) != len(values):
        raise UserError(f"finetune.train.seed = {seeds!r}: a seed is repeated")
    if own in values:
        raise UserError(
            f"finetune.train.seed = {own} is the workspace's own training; give other seeds"
        )
    overrides = ["-S", f"finetune.train.seed={','.join(str(v) for v in values)}"]
    return _queue_commands(root, overrides, name, jobs)


def with_intervals(columns: list[str], rows: list[tuple]) -> tuple[list[str], list[tuple]]:
    """Add ``low, high`` (95 % Clopper–Pearson) to rows with ``successes`` and ``pairs``."""
    from xspec.report.intervals import clopper_pearson

    if "successes" not in columns or "pairs" not in columns:
        raise UserError("the query gives no `successes` and `pairs` columns to bound")
    s, n = columns.index("successes"), columns.index("pairs")
    out = []
    for row in rows:
        low, high = (None, None) if not row[n] else clopper_pearson(row[s], row[n])
        out.append((*row, low, high))
    return [*columns, "low", "high"], out
