"""xspec experiments collect: every experiment's committed results in one DuckDB file."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import duckdb
import pytest
import yaml

from xspec.atomic import WriteError
from xspec.cli import main
from xspec.errors import UserError
from xspec.evaluation.results import open_database, query
from xspec.experiments import DB, collect, flatten, parse_exp_show, with_intervals

from .conftest import ROOT
from .test_results import make_study

TRANSFER = "finetune.variants.transfer.loss.transfer"


def _git(root: Path, *args: str) -> str:
    out = subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@localhost", *args],
        cwd=root, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return out.stdout.strip()


def _params(transfer: float) -> dict:
    return {
        "evaluate": {"thresholds": {"success_px": [2.0, 5.0, 10.0, 25.0]}},
        "finetune": {"variants": {"transfer": {"init": "multipoint_w", "loss": {
            "transfer": transfer, "descriptor": 1.0, "detector": 1.0}}}},
    }  # fmt: skip


def _commit(root: Path, transfer: float, db: Path | None, lock_md5: str | None = None) -> str:
    """Commit params.yaml, reports/results.duckdb (a copy of ``db``) and a dvc.lock recording
    its md5 (or ``lock_md5``); returns the commit."""
    (root / "params.yaml").write_text(yaml.safe_dump(_params(transfer)))
    target = root / DB
    if db is None:
        target.unlink(missing_ok=True)
    else:
        shutil.copy2(db, target)
    md5 = lock_md5 or (hashlib.md5(target.read_bytes()).hexdigest() if db else None)
    outs = [{"path": DB, "md5": md5}] if md5 else []
    (root / "dvc.lock").write_text(yaml.safe_dump({"stages": {"report": {"outs": outs}}}))
    _git(root, "add", "-A")
    _git(root, "commit", "-qm", f"transfer {transfer}")
    return _git(root, "rev-parse", "HEAD")


@pytest.fixture(scope="module")
def source_db(tmp_path_factory) -> Path:
    """A results database as build_database writes it (sift, transfer, superpoint not run)."""
    return make_study(tmp_path_factory.mktemp("study")).db


def _variant_db(tmp: Path, source: Path, name: str, scale: float) -> Path:
    """The database with transfer's ACEs scaled (another experiment's rows), and a second test
    set: transfer's rows again, their ACEs scaled twice as much."""
    path = tmp / f"{name}.duckdb"
    shutil.copy2(source, path)
    con = duckdb.connect(str(path))
    con.execute("UPDATE registration SET ace = ace * ? WHERE method = 'transfer'", [scale])
    con.execute("INSERT INTO second_test_methods SELECT * FROM methods WHERE method = 'transfer'")
    con.execute(
        "INSERT INTO second_test_registration SELECT * REPLACE (ace * ? AS ace) "
        "FROM registration WHERE method = 'transfer'",
        [2.0 * scale],
    )
    con.close()
    return path


OPTIONAL_TABLES = ("second_test_registration", "second_test_features", "second_test_matches",
                   "second_test_methods", "variants")  # fmt: skip


def _older_schema_db(tmp: Path, source: Path) -> Path:
    """The database as an older xspec wrote it: before MultiPoint's mAP columns (no
    ``features.n_gt_source``, ``n_gt_target``, ``matches.correct_source``), before the second
    test set's tables and ``variants``, and without their views."""
    path = tmp / "older.duckdb"
    shutil.copy2(source, path)
    con = duckdb.connect(str(path))
    for view in ("method_features", "method_success", "second_test_success", "test_set_success",
                 "ablation"):  # fmt: skip
        con.execute(f"DROP VIEW IF EXISTS {view}")
    for table in OPTIONAL_TABLES:
        con.execute(f"DROP TABLE {table}")
    for table, column in (("features", "n_gt_source"), ("features", "n_gt_target"),
                          ("matches", "correct_source")):  # fmt: skip
        con.execute(f"ALTER TABLE {table} DROP COLUMN {column}")
    con.close()
    return path


def _state(rev: str, name: str | None, params: dict, stamp: str | None = None) -> dict:
    data = {"rev": rev, "timestamp": stamp, "params": {"params.yaml": {"data": params}}}
    return {"rev": rev, "name": name, "data": data, "error": None, "experiments": None}


@pytest.fixture
def sweep(tmp_path: Path, source_db: Path):
    """A git repo: a baseline and, as DVC would list them, two experiments with results, one
    with a stale database, one that predates the database, one whose database has an older
    schema and one that failed."""
    root = tmp_path / "repo"
    (root / "reports/sql").mkdir(parents=True)
    shutil.copy2(ROOT / "reports/sql/views.sql", root / "reports/sql/views.sql")
    _git(root, "init", "-q")
    base = _commit(root, 1.0, source_db)
    shutil.copy2(source_db, tmp_path / "workspace.duckdb")
    revs = {}
    for name, weight, db, md5 in (
        ("exp-half", 0.5, _variant_db(tmp_path, source_db, "half", 0.5), None),
        ("exp-double", 2.0, _variant_db(tmp_path, source_db, "double", 3.0), None),
        ("exp-stale", 4.0, source_db, "0" * 32),
        ("exp-old", 8.0, None, None),
        ("exp-schema", 0.25, _older_schema_db(tmp_path, source_db), None),
    ):
        _git(root, "checkout", "-q", base)
        revs[name] = _commit(root, weight, db, md5)
    _git(root, "checkout", "-q", base)
    baseline = _state(base, "main", _params(1.0))
    baseline["experiments"] = [
        {"revs": [_state(revs[n], n, _params(w), f"2024-01-0{i + 1}T00:00:00")],
         "executor": None, "name": n}
        for i, (n, w) in enumerate(
            (("exp-half", 0.5), ("exp-double", 2.0), ("exp-stale", 4.0), ("exp-old", 8.0),
             ("exp-schema", 0.25))
        )
    ] + [
        {"revs": [{**_state("f" * 40, None, _params(16.0)),
                   "error": {"msg": "stage failed", "type": ""}}],
         "executor": {"state": "failed", "name": "exp-failed", "local": None},
         "name": "exp-failed"},
    ]  # fmt: skip
    entries = [_state("workspace", None, _params(1.0)), baseline]
    return root, parse_exp_show(entries, base), revs


def _rows(db: Path, sql: str) -> list[tuple]:
    con = open_database(db)
    try:
        return query(con, sql).rows
    finally:
        con.close()


def test_flatten_dotted_keys() -> None:
    assert flatten({"a": {"b": 1, "c": [1, 2]}, "d": {}}) == {"a.b": 1, "a.c": [1, 2], "d": {}}


def test_collect_every_experiment_with_params_and_reasons(
    sweep, tmp_path: Path, source_db: Path
) -> None:
    root, found, revs = sweep
    out = tmp_path / "experiments.duckdb"
    summary = collect(root, out, experiments=found)
    assert [s[0] for s in summary] == [
        "workspace", "exp-half", "exp-double", "exp-stale", "exp-old", "exp-schema",
        "exp-failed",
    ]  # fmt: skip
    assert not list(out.parent.glob(".*tmp*"))
    rows = _rows(
        out,
        f'SELECT experiment, rev, loaded, reason, "{TRANSFER}", changed FROM experiments',
    )
    by_name = {r[0]: r for r in rows}
    assert by_name["exp-half"][1:5] == (revs["exp-half"], True, None, 0.5)
    assert by_name["exp-half"][5] == f"{TRANSFER}=0.5"
    assert by_name["workspace"][2] is True and by_name["workspace"][5] == ""
    assert "stale" in by_name["exp-stale"][3] and not by_name["exp-stale"][2]
    assert "predates" in by_name["exp-old"][3]
    assert "failed" in by_name["exp-failed"][3] and "stage failed" in by_name["exp-failed"][3]
    n = _rows(source_db, "SELECT count(*) FROM registration")[0][0]
    old = _rows(_older_schema_db(tmp_path, source_db), "SELECT count(*) FROM registration")[0][0]
    counts = dict(_rows(out, "SELECT experiment, count(*) FROM registration GROUP BY ALL"))
    assert counts == {"workspace": n, "exp-half": n, "exp-double": n, "exp-schema": old}
    lacking = dict(_rows(out, "SELECT experiment, lacking FROM experiments"))
    assert lacking["exp-half"] == "" and "features.n_gt_source" in lacking["exp-schema"]
    assert set(OPTIONAL_TABLES) <= set(lacking["exp-schema"].split(", "))
    second = dict(_rows(out, "SELECT experiment, count(*) FROM second_test_registration "
                             "GROUP BY ALL"))  # fmt: skip
    n_transfer = _rows(source_db, "SELECT count(*) FROM registration WHERE method = 'transfer'")
    assert second == {"exp-half": n_transfer[0][0], "exp-double": n_transfer[0][0]}
    variants = dict(_rows(out, "SELECT experiment, count(*) FROM variants GROUP BY ALL"))
    n_variants = _rows(source_db, "SELECT count(*) FROM variants")[0][0]
    assert n_variants and variants == {e: n_variants for e in ("workspace", "exp-half",
                                                               "exp-double")}  # fmt: skip
    # the columns of results.duckdb, after experiment and rev
    for table in ("registration", "features", "matches"):
        ours = [r[0] for r in _rows(out, f"DESCRIBE {table}")]
        theirs = [r[0] for r in _rows(source_db, f"DESCRIBE {table}")]
        assert ours == ["experiment", "rev", *theirs]


def test_views_per_experiment_equal_each_database(sweep, tmp_path: Path) -> None:
    root, found, _ = sweep
    out = tmp_path / "experiments.duckdb"
    collect(root, out, experiments=found)
    for name, db in (("workspace", tmp_path / "workspace.duckdb"),
                     ("exp-double", tmp_path / "double.duckdb")):  # fmt: skip
        for view, order in (("method_success", "pipeline, method, eps"), ("method_features", "1"),
                            ("second_test_success", "pipeline, method, eps"),
                            ("ablation", "init, method")):  # fmt: skip
            ours = _rows(
                out,
                f"SELECT * EXCLUDE (experiment) FROM {view} WHERE experiment = '{name}' "
                f"ORDER BY {order}",
            )
            theirs = _rows(db, f"SELECT * FROM {view} ORDER BY {order}")
            assert ours == theirs
            assert ours or (view == "second_test_success" and name == "workspace")
    # the second test set's success follows its own rows, not the first test set's
    rows = _rows(out, "SELECT experiment, sum(successes) FROM second_test_success "
                      "WHERE experiment LIKE 'exp-%' GROUP BY ALL")  # fmt: skip
    assert dict(rows)["exp-half"] >= dict(rows)["exp-double"]
    schema = _rows(out, "SELECT count(*) FROM second_test_success WHERE experiment = 'exp-schema'")
    assert schema == [(0,)]


def test_collect_names_a_missing_views_file(sweep, tmp_path: Path) -> None:
    from xspec.experiments import ExperimentsError

    root, found, _ = sweep
    (root / "reports/sql/views.sql").unlink()
    out = tmp_path / "experiments.duckdb"
    with pytest.raises(ExperimentsError, match=r"reports/sql/views.sql: the views' SQL file"):
        collect(root, out, experiments=found)
    assert not out.exists()


def test_collect_twice_gives_the_same_content(sweep, tmp_path: Path) -> None:
    root, found, _ = sweep
    a, b = tmp_path / "a.duckdb", tmp_path / "b.duckdb"
    collect(root, a, experiments=found)
    collect(root, b, experiments=found)
    for table in ("experiments", "params", "registration", "features", "matches", "methods",
                  "second_test_registration", "variants", "method_features", "method_success",
                  "second_test_success", "ablation"):  # fmt: skip
        assert _rows(a, f"SELECT * FROM {table}") == _rows(b, f"SELECT * FROM {table}")


def test_sweep_sql_files(sweep, tmp_path: Path) -> None:
    root, found, _ = sweep
    out = tmp_path / "experiments.duckdb"
    collect(root, out, experiments=found)
    sql = (ROOT / "reports/sql/sweep_success.sql").read_text()
    con = open_database(out)
    try:
        result = query(con, sql)
    finally:
        con.close()
    rows = [dict(zip(result.columns, r, strict=True)) for r in result.rows]
    transfer = {(r["experiment"], r["eps"]): r for r in rows if r["method"] == "transfer"
                and r["pipeline"] == "weighted"}  # fmt: skip
    assert {k[0] for k in transfer} == {"workspace", "exp-half", "exp-double", "exp-schema"}
    assert transfer[("exp-half", 10.0)]["lambda_t"] == 0.5
    assert transfer[("workspace", 10.0)]["lambda_t"] == 1.0
    assert transfer[("exp-half", 10.0)]["lambda_d"] == 1.0
    assert all(r["lambda_t"] is None for r in rows if r["method"] == "sift")
    # a tripled ACE can only lose successes
    assert transfer[("exp-double", 10.0)]["successes"] <= transfer[("workspace", 10.0)][
        "successes"]  # fmt: skip
    columns, bounded = with_intervals(result.columns, result.rows)
    assert columns[-2:] == ["low", "high"]
    assert all(r[-2] <= r[columns.index("success")] <= r[-1] for r in bounded)

    pairs = _rows(out, (ROOT / "reports/sql/sweep_pairs.sql").read_text())
    assert pairs and {r[0] for r in pairs} == {"transfer"}
    assert all(r[8] != r[9] for r in pairs)


def test_cli_collect_and_success(sweep, tmp_path: Path, monkeypatch, capsys) -> None:
    root, found, _ = sweep
    monkeypatch.setattr("xspec.experiments.list_experiments", lambda *_a, **_k: found)
    out = tmp_path / "cli.duckdb"
    assert main(["experiments", "collect", "--repo", str(root), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "4 of 7 experiments loaded" in printed and "exp-old: no rows" in printed
    sql = ROOT / "reports/sql/sweep_success.sql"
    assert main(["experiments", "success", "--db", str(out), "-f", str(sql), "--format",
                 "json"]) == 0  # fmt: skip
    rows = json.loads(capsys.readouterr().out)
    assert rows and {"low", "high", "successes", "pairs"} <= set(rows[0])
    sql = 'SELECT count(*) AS n FROM experiments WHERE "' + TRANSFER + '" = 0.5'
    assert main(["query", sql, "--db", str(out), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == [{"n": 1}]
    # the query connection stays sandboxed
    assert main(["query", "SELECT * FROM read_text('/etc/hostname')", "--db", str(out)]) == 2


def test_sweep_commands_queue_a_grid_with_the_checkpoints(tmp_path: Path) -> None:
    from xspec.errors import UserError
    from xspec.experiments import sweep_commands

    shutil.copy2(ROOT / "tests/params.tiny.yaml", tmp_path / "params.yaml")  # a valid file
    for ckpt in ("models/pretrain/multipoint_w.ckpt", "models/finetune/transfer.ckpt"):
        (tmp_path / ckpt).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / ckpt).write_bytes(b"x")
    _git(tmp_path, "init", "-q")
    with pytest.raises(UserError, match="commit"):  # DVC's clone would lack the folders
        sweep_commands(tmp_path, "transfer", {"transfer": "1"})
    for folder in ("models/pretrain", "models/finetune"):
        (tmp_path / folder / ".gitignore").write_text("/*.ckpt\n")
    _git(tmp_path, "add", "-A")
    queue, run = sweep_commands(tmp_path, "transfer", {"transfer": "0.5, 2", "corner": "1"}, "lt")
    assert queue[3:] == [
        "exp", "run", "--queue", "-n", "lt",
        "-C", "models/finetune/transfer.ckpt", "-C", "models/pretrain/multipoint_w.ckpt",
        "-S", f"{TRANSFER}=0.5,2", "-S", "finetune.variants.transfer.loss.corner=1",
    ]  # fmt: skip
    assert run[3:] == ["exp", "run", "--run-all", "-j", "1"]
    for variant, grid in (("nope", {"transfer": "1"}), ("transfer", {"lr": "1"}),
                          ("transfer", {"transfer": "-1"}), ("transfer", {"transfer": "a,1"}),
                          ("transfer", {})):  # fmt: skip
        with pytest.raises(UserError):
            sweep_commands(tmp_path, variant, grid)


def test_seeds_commands_queue_one_training_per_seed(tmp_path: Path, dvc_runs, capsys) -> None:
    """Other seeds of finetune.train.seed, the checkpoints copied in; bad seeds and the
    workspace's own seed are refused before anything is queued (dvc_runs: none ran)."""
    from xspec.errors import UserError
    from xspec.experiments import seeds_commands

    shutil.copy2(ROOT / "tests/params.tiny.yaml", tmp_path / "params.yaml")
    (tmp_path / "models/finetune").mkdir(parents=True)
    (tmp_path / "models/finetune/transfer.ckpt").write_bytes(b"x")
    (tmp_path / "models/finetune/.gitignore").write_text("/*.ckpt\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "-A")
    own = yaml.safe_load((tmp_path / "params.yaml").read_text())["finetune"]["train"]["seed"]
    other = [own + 1, own + 2]
    queue, run = seeds_commands(tmp_path, f"{other[0]}, {other[1]}", "ft")
    assert queue[3:] == [
        "exp", "run", "--queue", "-n", "ft", "-C", "models/finetune/transfer.ckpt",
        "-S", f"finetune.train.seed={other[0]},{other[1]}",
    ]  # fmt: skip
    assert run[3:] == ["exp", "run", "--run-all", "-j", "1"]
    for bad, match in ((f"{own}", "workspace's own"), ("1,1", "repeated"), ("-1", "integers"),
                       ("1.5", "integers"), ("", "integers")):  # fmt: skip
        with pytest.raises(UserError, match=match):
            seeds_commands(tmp_path, bad)
    assert main(["experiments", "seeds", "x", "--repo", str(tmp_path)]) == 2
    assert "integers" in capsys.readouterr().err and dvc_runs == []


# The malicious params key of the review: it closed the CREATE TABLE and wrote p.txt.
EVIL_KEY = """z" BIGINT); COPY (SELECT 'x') TO 'p.txt'; CREATE TABLE t2 ("a"""


def test_params_key_is_quoted_not_run(sweep, tmp_path: Path, monkeypatch) -> None:
    root, found, _ = sweep
    monkeypatch.chdir(tmp_path)  # where DuckDB would write the relative p.txt
    found[0].params[EVIL_KEY] = 7
    out = tmp_path / "experiments.duckdb"
    collect(root, out, experiments=found)
    assert not list(tmp_path.rglob("p.txt")) and not list(root.rglob("p.txt"))
    assert _rows(out, "SELECT count(*) FROM information_schema.tables WHERE table_name = 't2'") == [
        (0,)
    ]
    quoted = '"' + EVIL_KEY.replace('"', '""') + '"'
    assert _rows(out, f"SELECT {quoted} FROM experiments WHERE experiment = 'workspace'") == [(7,)]


def test_collect_connection_is_sandboxed(sweep, tmp_path: Path, monkeypatch) -> None:
    """SQL run while collecting (here the project's views file) reaches no file."""
    root, found, _ = sweep
    monkeypatch.chdir(tmp_path)
    views = root / "reports/sql/views.sql"
    views.write_text(views.read_text() + f"\nCOPY (SELECT 'x') TO '{tmp_path}/p.txt';\n")
    out = tmp_path / "experiments.duckdb"
    with pytest.raises(UserError, match=r"views\.sql: Permission Error"):
        collect(root, out, experiments=found)
    assert not (tmp_path / "p.txt").exists() and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["repo", "workspace.duckdb", "half.duckdb", "double.duckdb", "older.duckdb"]
    )  # nothing partial: no .tmp, .wal or .lock


def test_keys_differing_only_in_case_are_one_error(
    sweep, tmp_path: Path, monkeypatch, capsys
) -> None:
    root, found, _ = sweep
    base = {"init": "multipoint_w", "loss": {"descriptor": 1.0}}
    found[1].params["finetune"]["variants"].update({"base": base, "Base": base})
    out = tmp_path / "experiments.duckdb"
    pair = r"'finetune.variants.base.init' and params key 'finetune.variants.Base.init'"
    with pytest.raises(UserError, match=pair + " differ only in case"):
        collect(root, out, experiments=found)
    assert not out.exists()
    monkeypatch.setattr("xspec.experiments.list_experiments", lambda *_a, **_k: found)
    assert main(["experiments", "collect", "--repo", str(root), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: experiment exp-half: params key") and err.count("\n") == 1
    found[1].params["finetune"]["variants"].pop("Base")
    found[1].params["STATE"] = 1  # a params key named as a column of experiments
    with pytest.raises(UserError, match=r"'STATE' and the column 'state' differ only in case"):
        collect(root, out, experiments=found)
    found[1].params[""] = found[1].params.pop("STATE")  # DuckDB has no empty name
    with pytest.raises(UserError, match=r"params key '' cannot be a column name"):
        collect(root, out, experiments=found)


_COLLECT = """import pickle, sys
from xspec.experiments import collect
collect(sys.argv[1], sys.argv[2], experiments=pickle.loads(open(sys.argv[3], 'rb').read()))
"""


def test_concurrent_collects_take_turns(sweep, tmp_path: Path) -> None:
    """Three real processes collect into one file at once: each waits for the lock."""
    import pickle
    import sys

    root, found, _ = sweep
    (tmp_path / "found.pickle").write_bytes(pickle.dumps(found))
    out = tmp_path / "out" / "experiments.duckdb"
    args = [sys.executable, "-c", _COLLECT, str(root), str(out), str(tmp_path / "found.pickle")]
    procs = [subprocess.Popen(args, stderr=subprocess.PIPE, text=True) for _ in range(3)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], errs
    assert not any("Traceback" in e for e in errs), errs
    assert sorted(p.name for p in out.parent.iterdir()) == ["experiments.duckdb"]
    collect(root, tmp_path / "alone.duckdb", experiments=found)
    for table in ("experiments", "registration", "method_success"):
        assert _rows(out, f"SELECT * FROM {table}") == _rows(
            tmp_path / "alone.duckdb", f"SELECT * FROM {table}"
        )


def test_collect_held_by_another_is_one_error_naming_its_pid(
    sweep, tmp_path: Path, monkeypatch, capsys
) -> None:
    import fcntl
    import os

    root, found, _ = sweep
    out = tmp_path / "experiments.duckdb"
    fd = os.open(tmp_path / ".experiments.duckdb.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, b"4242\n")
        with pytest.raises(UserError, match="is being written by another collect"):
            collect(root, out, experiments=found, wait=0.3)
        monkeypatch.setattr("xspec.experiments.list_experiments", lambda *_a, **_k: found)
        code = main(["experiments", "collect", "--repo", str(root), "--out", str(out),
                     "--wait", "0.3"])  # fmt: skip
        err = capsys.readouterr().err
        assert code == 2 and err.splitlines()[-1] == (
            f"error: {out} is being written by another collect (pid 4242); still after 0.3 s, "
            "so try again when it ends"
        )
        assert "note: waiting for the collect (pid 4242)" in err and not out.exists()
    finally:
        os.close(fd)
    collect(root, out, experiments=found, wait=0.3)  # released: it goes ahead
    assert out.is_file()


def test_collect_on_a_full_disk_is_one_error_and_keeps_the_earlier_file(
    sweep, full_disk: Path, monkeypatch, capsys
) -> None:
    root, found, _ = sweep
    out = full_disk / "experiments.duckdb"
    out.write_bytes(b"the earlier database")
    with pytest.raises(WriteError, match=f"^cannot write {out}: No space left on device$"):
        collect(root, out, experiments=found)
    assert out.read_bytes() == b"the earlier database"
    assert sorted(p.name for p in full_disk.iterdir()) == ["experiments.duckdb"]
    monkeypatch.setattr("xspec.experiments.list_experiments", lambda *_a, **_k: found)
    assert main(["experiments", "collect", "--repo", str(root), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"error: cannot write {out}: No space left on device\n"
    assert sorted(p.name for p in full_disk.iterdir()) == ["experiments.duckdb"]


def _tiny_sweep_repo(root: Path) -> Path:
    shutil.copy2(ROOT / "tests/params.tiny.yaml", root / "params.yaml")
    _git(root, "init", "-q")
    return root


@pytest.fixture
def dvc_runs(monkeypatch) -> list[list[str]]:
    """The DVC commands run (none is: each fails the test); git runs as it is."""
    ran: list[list[str]] = []
    real_run = subprocess.run

    def run(cmd, *args, **kwargs):
        if "dvc" in cmd:
            ran.append(cmd)
            raise AssertionError(f"ran {cmd}")
        return real_run(cmd, *args, **kwargs)

    monkeypatch.setattr(subprocess, "run", run)
    return ran


@pytest.mark.parametrize("values", ["inf,1e999", "0.5,1e999", "1_0", ".nan", "nan", "1,", "-0.1"])
def test_sweep_values_checked_before_anything_is_queued(
    tmp_path: Path, capsys, dvc_runs: list, values: str
) -> None:
    """inf, 1e999 (inf to YAML and DVC) and 1_0 (a string to them) used to be queued and run."""
    root = _tiny_sweep_repo(tmp_path)
    code = main(["experiments", "sweep", "transfer", f"transfer={values}", "--run", "--repo",
                 str(root)])  # fmt: skip
    err = capsys.readouterr().err
    bad = next(v for v in values.split(",") if v not in ("0.5", "1"))
    assert code == 2 and dvc_runs == [] and err.count("\n") == 1, err
    assert err.startswith(f"error: {TRANSFER} = {bad!r}: give finite numbers >= 0"), err


def test_sweep_checks_the_params_file_of_each_point(tmp_path: Path, capsys, dvc_runs) -> None:
    root = _tiny_sweep_repo(tmp_path)
    text = (root / "params.yaml").read_text()
    (root / "params.yaml").write_text(
        text.replace("transfer: {init: multipoint_w,", "transfer: {init: nope,")
    )
    code = main(["experiments", "sweep", "transfer", "transfer=0.5,2", "--repo", str(root)])
    err = capsys.readouterr().err
    assert code == 2 and dvc_runs == [] and err.count("\n") == 1
    assert err.startswith("error: sweep point transfer=0.5: ") and "init = 'nope'" in err


def test_trainings_pool_table_iv_over_the_experiments(
    sweep, tmp_path: Path, monkeypatch, capsys
) -> None:
    """Three experiments as trainings: transfer against base (base's rows added here, each
    experiment's transfer rows with ACE doubled), pooled per test pair: the numbers of
    training_pairs.sql through xspec.trainings equal pooled_difference of the arrays read
    back by hand; an unknown experiment is one error."""
    import numpy as np

    from xspec.report.pooled_tests import pooled_difference
    from xspec.trainings import pooled_table

    root, found, _ = sweep
    out = tmp_path / "t.duckdb"
    collect(root, out, experiments=found)
    con = duckdb.connect(str(out))
    con.execute(
        "INSERT INTO registration SELECT * REPLACE ('base' AS method, ace * 2 AS ace) "
        "FROM registration WHERE method = 'transfer'"
    )
    con.close()
    names = ["workspace", "exp-half", "exp-double"]
    sql = (ROOT / "reports/sql/training_pairs.sql").read_text()
    result = _rows(out, sql)
    con = open_database(out)
    try:
        columns = query(con, sql).columns
    finally:
        con.close()
    rows = [dict(zip(columns, r, strict=True)) for r in result]
    assert {(r["method"], r["reference"]) for r in rows} == {("transfer", "base")}
    text, results = pooled_table(rows, names, draws=500)
    for eps in (2.0, 10.0):
        got = {
            e: sorted((r["pair"], r["success"], r["reference_success"]) for r in rows
                      if r["experiment"] == e and r["eps"] == eps)
            for e in names
        }  # fmt: skip
        method = np.array([[s for _, s, _ in got[e]] for e in names])
        reference = np.array([[s for _, _, s in got[e]] for e in names])
        expected = pooled_difference(method, reference, draws=500)
        assert results[(("transfer", "base"), eps)] == expected
    assert "| `transfer` − `base` | 4 | 3 |" in text and "Holm" in text
    monkeypatch.chdir(ROOT)
    assert main(["experiments", "trainings", "--db", str(out), "--experiments",
                 "workspace,exp-half,exp-double"]) == 0  # fmt: skip
    assert "`transfer` − `base`" in capsys.readouterr().out
    assert main(["experiments", "trainings", "--db", str(out), "--experiments",
                 "workspace,nope"]) == 2  # fmt: skip
    assert "nope" in capsys.readouterr().err
