"""xspec query: a time limit, Ctrl-C, a row cap, empty SQL, duplicate JSON columns."""

from __future__ import annotations

import csv
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import duckdb
import pytest

from xspec.cli import main

ENDLESS = "SELECT count(*) FROM range(1000000000000000)"  # hours of work for DuckDB


@pytest.fixture
def db(tmp_path: Path) -> Path:
    """A real DuckDB database with one small table."""
    path = tmp_path / "results.duckdb"
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE t AS SELECT range AS i FROM range(5)")
    con.close()
    return path


def test_timeout_stops_a_long_query(db: Path, capsys) -> None:
    start = time.monotonic()
    assert main(["query", ENDLESS, "--db", str(db), "--timeout", "1"]) == 2
    assert time.monotonic() - start < 15
    assert capsys.readouterr().err == "error: query stopped after 1 s (--timeout)\n"


def _opened(pid: int, path: Path) -> bool:
    fds = Path(f"/proc/{pid}/fd")
    try:
        return any(os.path.realpath(fd) == str(path.resolve()) for fd in fds.iterdir())
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs Linux /proc")
def test_ctrl_c_stops_a_running_query(db: Path) -> None:
    """A real SIGINT to the command, as Ctrl-C sends it, while DuckDB runs the query."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "xspec.cli", "query", ENDLESS, "--db", str(db)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # a shell's background job ignores SIGINT, and Python keeps that: undo it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not _opened(proc.pid, db) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)  # until the database is open: imports take a while
        assert proc.poll() is None, proc.communicate()
        time.sleep(1.0)  # the query runs
        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        _, err = proc.communicate(timeout=15)
        assert time.monotonic() - sent < 10
        assert proc.returncode == 130 and err == "error: query interrupted\n", err
    finally:
        proc.kill()
        proc.wait()


def test_max_rows_cuts_and_streams(db: Path, capsys) -> None:
    """A trillion rows: only the first N + 1 are ever fetched, or this would not end."""
    sql = "SELECT range AS i FROM range(1000000000000)"
    args = ["query", sql, "--db", str(db), "--format", "csv", "--timeout", "60"]
    assert main([*args, "--max-rows", "3"]) == 0
    out = capsys.readouterr()
    assert list(csv.reader(io.StringIO(out.out))) == [["i"], ["0"], ["1"], ["2"]]
    assert out.err == "note: output cut at 3 rows (--max-rows)\n"
    # exactly N rows: nothing cut, no note; 0: no cap
    assert main(["query", "SELECT * FROM t", "--db", str(db), "--max-rows", "5"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["query", "SELECT * FROM t", "--db", str(db), "--max-rows", "0"]) == 0
    assert capsys.readouterr().out.endswith("(5 rows)\n")


@pytest.mark.parametrize(
    "flag", [["--timeout", "-1"], ["--timeout", "nan"], ["--max-rows", "-2"], ["--max-rows", "x"]]
)
def test_bad_limits_are_one_error(db: Path, capsys, flag: list[str]) -> None:
    assert main(["query", "SELECT 1", "--db", str(db), *flag]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {flag[0]} {flag[1]}:") and err.count("\n") == 1


@pytest.mark.parametrize("sql", ["", "   ", "-- hi", "/* x */", "\n-- a\n/* b */\n"])
def test_no_statement_is_one_error(db: Path, capsys, sql: str) -> None:
    assert main(["query", sql, "--db", str(db)]) == 2
    assert capsys.readouterr().err == "error: no SQL statement given (only blanks or comments)\n"


def test_json_refuses_duplicate_column_names(db: Path, capsys) -> None:
    assert main(["query", "SELECT 1 AS a, 2 AS a", "--db", str(db), "--format", "json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: column 'a' appears twice") and "alias" in err
    assert err.count("\n") == 1
    # the table and CSV show both columns, as they are
    assert main(["query", "SELECT 1 AS a, 2 AS a", "--db", str(db), "--format", "csv"]) == 0
    assert capsys.readouterr().out == "a,a\n1,2\n"
