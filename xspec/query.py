"""Running a user's SQL (``xspec query``) with a time limit, Ctrl-C and a row cap.

DuckDB runs a statement in C++ and does not return to Python until it ends, so neither a
SIGINT nor a timer can stop it from the thread that runs it. :func:`run_query` runs the query
(and the fetch) in a worker thread; the main thread waits, and on the timeout or a Ctrl-C calls
``con.interrupt()``, which makes DuckDB abandon the query. The result is fetched with
``fetchmany``: at most ``max_rows + 1`` rows are ever held in memory.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import duckdb

from xspec.errors import UserError
from xspec.evaluation.results import QueryResult, ResultsError

TIMEOUT = 300.0  # seconds a query may run (--timeout)
MAX_ROWS = 10_000  # rows printed (--max-rows; 0: no cap)
_POLL = 0.1  # seconds between the main thread's looks at the worker
_GRACE = 10.0  # seconds an interrupted query is given to stop


class QueryStopped(UserError):
    """The query ran past its ``--timeout``."""


class QueryInterrupted(UserError):
    """The user pressed Ctrl-C (SIGINT) while the query ran."""


def parse_timeout(text: str) -> float:
    """``--timeout``: seconds >= 0 (0: no limit); UserError otherwise."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise UserError(f"--timeout {text}: give seconds >= 0 (0: no limit)")
    return value


def parse_max_rows(text: str) -> int:
    """``--max-rows``: an integer >= 0 (0: no cap); UserError otherwise."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise UserError(f"--max-rows {text}: give a whole number >= 0 (0: no cap)")
    return value


def _fetch(con: duckdb.DuckDBPyConnection, sql: str, max_rows: int) -> tuple[QueryResult, bool]:
    """Run ``sql`` and fetch at most ``max_rows`` rows (all for 0); (result, whether cut)."""
    try:
        cursor = con.execute(sql)
        if cursor is None:  # DuckDB found no statement: blanks or comments only
            raise UserError("no SQL statement given (only blanks or comments)")
        if cursor.description is None:
            return QueryResult([], []), False
        columns = [d[0] for d in cursor.description]
        rows = cursor.fetchmany(max_rows + 1) if max_rows else cursor.fetchall()
    except duckdb.Error as err:
        raise ResultsError(f"query failed: {err}") from err
    cut = bool(max_rows) and len(rows) > max_rows
    return QueryResult(columns, rows[:max_rows] if cut else rows), cut


def _stop(con: duckdb.DuckDBPyConnection, done: threading.Event) -> None:
    """Interrupt the query until its worker is ``done`` (at most :data:`_GRACE` seconds); a
    further Ctrl-C meanwhile changes nothing."""
    deadline = time.monotonic() + _GRACE
    while not done.is_set() and time.monotonic() < deadline:
        try:
            con.interrupt()  # again each time: one sent before DuckDB started is lost
            done.wait(_POLL)
        except KeyboardInterrupt:
            continue


def run_query(
    con: duckdb.DuckDBPyConnection,
    sql: str,
    timeout: float = TIMEOUT,
    max_rows: int = MAX_ROWS,
) -> tuple[QueryResult, bool]:
    """Run ``sql`` on ``con``; returns (its first ``max_rows`` rows, whether there were more).

    Args:
        timeout: seconds it may run (0: no limit).
        max_rows: rows to fetch at most (0: all).

    Raises:
        ResultsError: DuckDB rejected the query (its message is kept).
        UserError: no statement in ``sql`` (empty, blank, comments only).
        QueryStopped: it ran past ``timeout``; QueryInterrupted: Ctrl-C. Either way DuckDB
            was told to stop and the connection can be closed.
    """
    outcome: dict[str, Any] = {}
    done = threading.Event()  # not Thread.join: a Ctrl-C inside join() can corrupt its state

    def work() -> None:
        try:
            outcome["result"] = _fetch(con, sql, max_rows)
        except BaseException as err:  # handed to the main thread
            outcome["error"] = err
        finally:
            done.set()

    deadline = time.monotonic() + timeout if timeout else math.inf
    try:
        threading.Thread(target=work, name="xspec-query", daemon=True).start()
        while not done.wait(max(0.0, min(_POLL, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                _stop(con, done)
                raise QueryStopped(f"query stopped after {timeout:g} s (--timeout)")
    except KeyboardInterrupt:
        _stop(con, done)
        raise QueryInterrupted("query interrupted") from None
    if "error" in outcome:
        raise outcome["error"]
    return outcome["result"]
