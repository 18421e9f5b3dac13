"""How fast `xspec experiments collect` and a GROUP BY over its rows are.

Synthesises, in a temporary git repository, 20 DVC experiments of the default study: commits
under ``refs/exps/`` (where ``dvc exp run`` puts them) on one baseline, each with its own
``params.yaml`` (``finetune.variants.transfer.loss.transfer`` swept), ``dvc.lock`` (recording the
database's md5) and ``reports/results.duckdb``: a copy of the committed default-run database
(``--source``, 720 registration, 384 features and ~28,000 match rows) with the ACEs of
``transfer`` and the distances of its matches perturbed per experiment, so every experiment's
rows differ. Nothing is trained. Then it times

1. ``collect`` over the 20 experiments and the workspace, `dvc exp show --json` included
   (target <= 10 s);
2. a GROUP BY (experiment, method) with counts and means over 10 million match rows (the matches
   of the collected database repeated, with a distinct experiment per copy; target <= 1 s).

Usage: ``python benchmarks/experiments_speed.py [--source reports/results.duckdb]``
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import duckdb
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from xspec.evaluation.results import open_database  # noqa: E402
from xspec.experiments import DB, collect  # noqa: E402

N_EXPERIMENTS = 20
N_MATCHES = 10_000_000


def _git(root: Path, *args: str, stdin: str | None = None) -> str:
    out = subprocess.run(
        ["git", "-c", "user.name=bench", "-c", "user.email=bench@localhost", *args],
        cwd=root, input=stdin, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return out.stdout.strip()


def _write_commit(root: Path, params: dict, db: Path) -> None:
    shutil.copy2(db, root / DB)
    md5 = hashlib.md5((root / DB).read_bytes()).hexdigest()
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    (root / "dvc.lock").write_text(
        yaml.safe_dump(
            {"schema": "2.0", "stages": {"report": {"outs": [{"path": DB, "md5": md5}]}}}
        )
    )
    _git(root, "add", "-A")


def synthesise(root: Path, source: Path) -> None:
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    (root / "reports").mkdir(parents=True)
    shutil.copytree(ROOT / ".dvc", root / ".dvc", ignore=shutil.ignore_patterns("tmp", "cache"))
    _git(root, "init", "-q")
    _write_commit(root, params, source)
    _git(root, "commit", "-qm", "baseline")
    base = _git(root, "rev-parse", "HEAD")
    scratch = root.parent / "exp.duckdb"
    for i in range(N_EXPERIMENTS):
        weight = round(0.25 * (i + 1), 2)
        params["finetune"]["variants"]["transfer"]["loss"]["transfer"] = weight
        shutil.copy2(source, scratch)
        con = duckdb.connect(str(scratch))
        con.execute(
            "UPDATE registration SET ace = ace * (1 + ? * hash(pair) % 7 / 10.0) "
            "WHERE method = 'transfer'",
            [i],
        )
        con.execute(
            "UPDATE matches SET distance = distance + ? / 100.0 WHERE method = 'transfer'", [i]
        )
        con.close()
        _write_commit(root, params, scratch)
        tree = _git(root, "write-tree")
        commit = _git(root, "commit-tree", tree, "-p", base, "-m", f"exp {i}")
        _git(root, "update-ref", f"refs/exps/{base[:2]}/{base[2:]}/sweep-{i + 1}", commit)
    _git(root, "checkout", "-q", "-f", base)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=str(ROOT / "reports/results.duckdb"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "study"
        t0 = time.perf_counter()
        synthesise(root, Path(args.source))
        print(f"synthesised {N_EXPERIMENTS} experiments in {time.perf_counter() - t0:.1f} s")
        out = Path(tmp) / "experiments.duckdb"
        t0 = time.perf_counter()
        summary = collect(root, out)
        collect_s = time.perf_counter() - t0
        loaded = sum(ok for _, ok, _ in summary)
        con = duckdb.connect(str(out), read_only=True)
        n = con.execute("SELECT count(*) FROM matches").fetchone()[0]
        con.close()
        print(
            f"collect: {collect_s:.2f} s for {len(summary)} experiments "
            f"({loaded} loaded, {n} match rows) [target <= 10 s]"
        )

        big = Path(tmp) / "big.duckdb"
        con = duckdb.connect(str(big))
        con.execute(f"ATTACH '{out}' AS e (READ_ONLY)")
        copies = -(-N_MATCHES // n)
        con.execute(
            "CREATE TABLE matches AS SELECT m.experiment || '#' || c.i AS experiment, "
            "m.* EXCLUDE (experiment) FROM e.matches m, range(?) c(i) LIMIT ?",
            [copies, N_MATCHES],
        )
        con.close()
        con = open_database(big)
        sql = (
            "SELECT experiment, method, count(*) AS n, count_if(correct) AS correct, "
            "avg(distance) AS distance FROM matches GROUP BY experiment, method"
        )
        con.execute(sql).fetchall()  # warm: the file's pages in memory
        t0 = time.perf_counter()
        groups = len(con.execute(sql).fetchall())
        group_s = time.perf_counter() - t0
        rows = con.execute("SELECT count(*) FROM matches").fetchone()[0]
        con.close()
        print(f"GROUP BY over {rows} match rows: {group_s:.3f} s, {groups} groups [target <= 1 s]")
    return 0 if collect_s <= 10 and group_s <= 1 else 1


if __name__ == "__main__":
    sys.exit(main())
