"""The results database: schema, loading from the evaluate CSV files, errors, mAP in SQL."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import duckdb
import numpy as np
import pytest

from xspec.evaluation.results import (
    FEATURES_CSV,
    MATCHES_CSV,
    REGISTRATION_CSV,
    SCHEMA,
    ResultsError,
    build_database,
    open_database,
    query,
)
from xspec.evaluation.score import (
    FEATURE_COLUMNS,
    MATCH_COLUMNS,
    REGISTRATION_COLUMNS,
    Rows,
    write_rows,
)
from xspec.params import Params, validate_params
from xspec.report.tables import run_sql_file

from .conftest import ROOT, tiny_params

SQL = ROOT / "reports/sql"
VIEWS = SQL / "views.sql"
INF = math.inf
H_GT = np.array([[1.0, 0.0, 4.0], [0.0, 1.0, -3.0], [0.0, 0.0, 1.0]])
PAIRS = ["e01_noon_00000", "e01_noon_00001", "e01_noon_00002", "e01_noon_00003"]
# Known answers: ACE per pair (inf: a failed estimate).
ACE = {
    ("sift", "classical"): [1.0, 3.0, INF, 30.0],  # success@2,5,10,25 = .25 .5 .5 .5
    ("transfer", "classical"): [0.5, 1.5, 8.0, 20.0],  # .5 .5 .75 1
    ("transfer", "weighted"): [INF, 4.0, math.nan, 100.0],  # 0 .25 .25 .25 (nan: a failure)
}
SUCCESS = {
    ("sift", "classical"): [0.25, 0.5, 0.5, 0.5],
    ("transfer", "classical"): [0.5, 0.5, 0.75, 1.0],
    ("transfer", "weighted"): [0.0, 0.25, 0.25, 0.25],
}
REPEATABILITY = {"sift": [0.1, math.nan, 0.3, 0.5], "transfer": [0.2, 0.4, 0.6, 0.8]}


@dataclass(frozen=True)
class Study:
    """Hand-written result files: their folders, params and the built database."""

    root: Path
    dirs: dict[str, Path]
    params: Params
    db: Path
    matches: dict[str, tuple[list[np.ndarray], list[np.ndarray]]]  # per pair distances, correct


def _h_est(ace: float) -> np.ndarray:
    """An estimate that is off by a shift of ``ace`` px in x (so its ACE is ``ace``)."""
    shift = np.eye(3)
    shift[0, 2] = ace
    return H_GT @ shift


def _registration(method: str, pipeline: str, pair: str, ace: float) -> dict:
    failed = not math.isfinite(ace)
    est = np.full(9, np.nan) if failed else _h_est(ace).reshape(9)
    return {
        "method": method, "pipeline": pipeline, "pair": pair, "flight": "e01_noon",
        "ace": ace, "n_matches": 10, "n_inliers": 0 if failed else 6, "failed": failed,
        "reason": 'RANSAC failed: "x, y"' if failed else "",
        "seconds_features": 0.5, "seconds_registration": 0.25,
        **{f"h_gt_{i}": float(v) for i, v in enumerate(H_GT.reshape(9))},
        **{f"h_est_{i}": float(v) for i, v in enumerate(est)},
    }  # fmt: skip


def _params(root: Path, checkpoint: Path | None) -> Params:
    raw = tiny_params()
    methods = raw["evaluate"]["methods"]
    if checkpoint is not None:
        methods["transfer"]["source"] = str(checkpoint)
    return validate_params(raw, root / "params.yaml")


def make_study(root: Path, checkpoint: Path | None = None) -> Study:
    """sift (classical), transfer (classical + weighted), superpoint (not run)."""
    rng = np.random.default_rng(0)
    dirs, matches = {}, {}
    for method in ("sift", "transfer", "superpoint"):
        rows = Rows()
        dist_all, corr_all = [], []
        for (m, pipeline), aces in ACE.items():
            if m == method:
                rows.registration += [
                    _registration(m, pipeline, p, a) for p, a in zip(PAIRS, aces, strict=True)
                ]
        if method != "superpoint":
            for i, pair in enumerate(PAIRS):
                rows.features.append(
                    {"method": method, "pair": pair, "flight": "e01_noon",
                     "n_keypoints": 100.0 + i, "repeatability": REPEATABILITY[method][i],
                     "matching_score": 0.1, "mma": math.nan if i == 0 else 0.2}
                )  # fmt: skip
                n = 0 if i == 0 else 30
                # integer distances: many ties, broken by file order as Python's stable sort
                distance = rng.integers(0, 8, n).astype(float)
                correct = rng.random(n) < 0.3
                dist_all.append(distance)
                corr_all.append(correct)
                rows.matches += [
                    {"method": method, "pair": pair, "distance": d, "correct": bool(c)}
                    for d, c in zip(distance, correct, strict=True)
                ]
        not_run = "superpoint: no weights file given" if method == "superpoint" else ""
        dirs[method] = root / "results" / method
        write_rows(rows, dirs[method], not_run)
        matches[method] = (dist_all, corr_all)
    params = _params(root, checkpoint)
    db = root / "results.duckdb"
    build_database(db, dirs, params, "abc123", VIEWS)
    return Study(root, dirs, params, db, matches)


def _reference_map(distances: list[np.ndarray], correct: list[np.ndarray]) -> float:
    """The test's oracle of the views' mAP: all matches pooled, ranked by ascending distance
    (ties in file order), sum of precision@k at the correct ones / number of correct."""
    ranked = np.concatenate(correct)[np.argsort(np.concatenate(distances), kind="stable")]
    if not ranked.any():
        return 0.0
    precision = np.cumsum(ranked) / np.arange(1, len(ranked) + 1)
    return float(precision[ranked].sum() / ranked.sum())


def _views_only() -> duckdb.DuckDBPyConnection:
    """An in-memory database with the schema and the views, no rows."""
    con = duckdb.connect()
    con.execute(SCHEMA)
    con.execute(VIEWS.read_text())
    return con


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Study:
    return make_study(tmp_path_factory.mktemp("results"))


def fetch(db: Path, sql: str) -> list[tuple]:
    con = open_database(db)
    try:
        return query(con, sql).rows
    finally:
        con.close()


def records(db: Path, name: str) -> list[dict]:
    con = open_database(db)
    try:
        result = run_sql_file(con, SQL / name)
    finally:
        con.close()
    return [dict(zip(result.columns, r, strict=True)) for r in result.rows]


class TestSchema:
    def test_csv_columns_are_what_evaluate_writes(self) -> None:
        assert list(REGISTRATION_CSV) == REGISTRATION_COLUMNS
        assert list(FEATURES_CSV) == FEATURE_COLUMNS
        assert list(MATCHES_CSV) == MATCH_COLUMNS

    def test_tables_and_row_counts(self, study: Study) -> None:
        tables = {r[0] for r in fetch(study.db, "SELECT table_name FROM information_schema.tables")}
        assert {"registration", "features", "matches", "methods", "runs"} <= tables
        counts = dict(
            fetch(
                study.db,
                "SELECT 'registration', count(*) FROM registration UNION ALL "
                "SELECT 'features', count(*) FROM features UNION ALL "
                "SELECT 'matches', count(*) FROM matches",
            )
        )
        n_matches = sum(len(d) for ds, _ in study.matches.values() for d in ds)
        assert counts == {"registration": 12, "features": 8, "matches": n_matches}


class TestBuildDatabase:
    def test_values_types_and_failures(self, study: Study) -> None:
        rows = fetch(
            study.db,
            "SELECT pair, ace, failed, reason, seconds, h_est_2 FROM registration "
            "WHERE method = 'transfer' AND pipeline = 'weighted' ORDER BY pair",
        )
        assert [r[1] for r in rows] == [INF, 4.0, INF, 100.0]  # NaN ACE -> +inf
        assert [r[2] for r in rows] == [True, False, True, False]
        assert rows[0][3] == 'RANSAC failed: "x, y"' and rows[1][3] == ""  # quoted commas
        assert rows[1][4] == pytest.approx(0.75)
        assert rows[0][5] is None and rows[1][5] == pytest.approx(4.0 + 4.0)

    def test_nan_becomes_null(self, study: Study) -> None:
        rows = fetch(study.db, "SELECT avg(repeatability), count(mma) FROM features "
                     "WHERE method = 'sift'")  # fmt: skip
        assert rows[0][0] == pytest.approx(np.nanmean(REPEATABILITY["sift"]))
        assert rows[0][1] == 3

    def test_runs_and_methods(self, study: Study) -> None:
        run, git_rev, params = fetch(study.db, "SELECT run, git_rev, params FROM runs")[0]
        assert git_rev == "abc123" and len(run) == 12
        assert json.loads(params)["evaluate"]["seed"] == study.params.evaluate.seed
        methods = fetch(
            study.db, "SELECT method, kind, pipelines, threshold, not_run FROM methods "
            "ORDER BY position",
        )  # fmt: skip
        assert [m[0] for m in methods] == ["sift", "superpoint", "transfer"]  # params order
        by_name = {m[0]: m for m in methods}
        assert by_name["transfer"][2] == ["classical", "weighted"]
        assert by_name["transfer"][3] == pytest.approx(1.5e-2)  # Learned's default
        assert by_name["sift"][3] is None and by_name["sift"][4] is None
        assert "no weights" in by_name["superpoint"][4]

    def test_rebuild_replaces_rows(self, study: Study, tmp_path: Path) -> None:
        db = tmp_path / "r.duckdb"
        first = build_database(db, study.dirs, study.params, "a", VIEWS)
        second = build_database(db, study.dirs, study.params, "b", VIEWS)
        assert first == second
        assert fetch(db, "SELECT count(*), min(git_rev) FROM runs") == [(1, "b")]
        assert fetch(db, "SELECT count(*) FROM registration")[0][0] == 12
        assert not list(tmp_path.glob(".*tmp*"))

    def test_threshold_option(self, study: Study, tmp_path: Path) -> None:
        raw = tiny_params()
        raw["evaluate"]["methods"]["transfer"]["options"] = {"threshold": 0.005}
        params = validate_params(raw)
        db = tmp_path / "r.duckdb"
        build_database(db, {"transfer": study.dirs["transfer"]}, params, "a", VIEWS)
        assert fetch(db, "SELECT threshold, not_run FROM methods") == [(0.005, None)]


class TestBuildErrors:
    def _copy(self, study: Study, tmp_path: Path) -> dict[str, Path]:
        import shutil

        dirs = {}
        for method, folder in study.dirs.items():
            dirs[method] = tmp_path / method
            shutil.copytree(folder, dirs[method])
        return dirs

    @pytest.mark.parametrize(
        ("file", "message"),
        [("features.csv", "result file not found"), ("method.json", "method status not found")],
    )
    def test_missing_file_names_the_file(
        self, study: Study, tmp_path: Path, file: str, message: str
    ) -> None:
        dirs = self._copy(study, tmp_path)
        (dirs["sift"] / file).unlink()
        with pytest.raises(ResultsError, match=rf"sift/{file}: {message}"):
            build_database(tmp_path / "r.duckdb", dirs, study.params, "a", VIEWS)

    def test_bad_value_names_the_file(self, study: Study, tmp_path: Path) -> None:
        dirs = self._copy(study, tmp_path)
        path = dirs["transfer"] / "registration.csv"
        lines = path.read_text().splitlines()
        cells = lines[2].split(",")
        cells[4] = "not-a-number"
        lines[2] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(ResultsError, match=r"transfer/registration\.csv: malformed CSV"):
            build_database(tmp_path / "r.duckdb", dirs, study.params, "a", VIEWS)

    def test_wrong_header_names_the_file(self, study: Study, tmp_path: Path) -> None:
        dirs = self._copy(study, tmp_path)
        path = dirs["sift"] / "matches.csv"
        path.write_text(path.read_text().replace("distance", "dist", 1))
        with pytest.raises(ResultsError, match=r"sift/matches\.csv: malformed CSV header"):
            build_database(tmp_path / "r.duckdb", dirs, study.params, "a", VIEWS)

    def test_empty_file_names_the_file(self, study: Study, tmp_path: Path) -> None:
        dirs = self._copy(study, tmp_path)
        (dirs["sift"] / "matches.csv").write_text("")
        with pytest.raises(ResultsError, match=r"sift/matches\.csv: empty file"):
            build_database(tmp_path / "r.duckdb", dirs, study.params, "a", VIEWS)

    def test_rows_of_another_method(self, study: Study, tmp_path: Path) -> None:
        dirs = {"sift": study.dirs["transfer"]}
        with pytest.raises(ResultsError, match=r"rows of method \['transfer'\]"):
            build_database(tmp_path / "r.duckdb", dirs, study.params, "a", VIEWS)

    def test_not_run_with_rows(self, study: Study, tmp_path: Path) -> None:
        dirs = self._copy(study, tmp_path)
        (dirs["sift"] / "method.json").write_text('{"not_run": "no weights"}')
        with pytest.raises(ResultsError, match="marked not run"):
            build_database(tmp_path / "r.duckdb", dirs, study.params, "a", VIEWS)

    def test_missing_views_name_the_file(self, study: Study, tmp_path: Path) -> None:
        with pytest.raises(ResultsError, match=r"views\.sql: the views' SQL file is missing"):
            build_database(
                tmp_path / "r.duckdb", study.dirs, study.params, "a", tmp_path / "views.sql"
            )

    def test_unknown_method(self, study: Study, tmp_path: Path) -> None:
        with pytest.raises(ResultsError, match="no such method"):
            build_database(
                tmp_path / "r.duckdb", {"nope": study.dirs["sift"]}, study.params, "a", VIEWS
            )

    def test_failed_rebuild_keeps_the_old_database(self, study: Study, tmp_path: Path) -> None:
        dirs = self._copy(study, tmp_path)
        db = tmp_path / "r.duckdb"
        build_database(db, dirs, study.params, "a", VIEWS)
        (dirs["sift"] / "registration.csv").unlink()
        with pytest.raises(ResultsError):
            build_database(db, dirs, study.params, "b", VIEWS)
        assert fetch(db, "SELECT git_rev FROM runs") == [("a",)]

    def test_open_missing_database(self, tmp_path: Path) -> None:
        with pytest.raises(ResultsError, match="no results database"):
            open_database(tmp_path / "none.duckdb")

    def test_bad_query_keeps_duckdb_message(self, study: Study) -> None:
        with pytest.raises(ResultsError, match="query failed: .*nope"):
            fetch(study.db, "SELECT * FROM nope")


class TestSql:
    def test_table1_success_rates(self, study: Study) -> None:
        rows = records(study.db, "table1_success.sql")
        got: dict[tuple[str, str], list[float | None]] = {}
        for r in rows:
            got.setdefault((r["method"], r["pipeline"]), []).append(r["success"])
        assert got[("superpoint", "classical")] == [None] * 4
        for key, expected in SUCCESS.items():
            assert got[key] == pytest.approx(expected)
        assert [r["eps"] for r in rows[:4]] == [2.0, 5.0, 10.0, 25.0]

    def test_map_of_a_hand_computed_ranking(self, tmp_path: Path) -> None:
        """Ranks by distance: correct, wrong, correct, wrong -> AP = (1/1 + 2/3) / 2."""
        con = _views_only()
        con.executemany(
            "INSERT INTO matches VALUES ('m', 'p', ?, ?, ?)",
            [(0.3, True, 0), (0.1, True, 1), (0.4, False, 2), (0.2, False, 3)],
        )
        con.execute("INSERT INTO features VALUES ('m', 'p', '', 10, 0.5, 0.1, 0.2)")
        got = con.execute("SELECT map FROM method_features WHERE method = 'm'").fetchone()[0]
        assert got == pytest.approx((1 + 2 / 3) / 2, abs=1e-12)

    def test_map_without_correct_matches_is_zero_and_without_matches_null(self) -> None:
        con = _views_only()
        con.executemany(
            "INSERT INTO matches VALUES ('wrong', 'p', ?, false, ?)", [(0.1, 0), (0.2, 1)]
        )
        for method in ("wrong", "none"):
            con.execute(f"INSERT INTO features VALUES ('{method}', 'p', '', 10, 0.5, 0.1, 0.2)")
        got = dict(con.execute("SELECT method, map FROM method_features").fetchall())
        assert got == {"wrong": 0.0, "none": None}

    def test_map_equals_the_reference(self, study: Study) -> None:
        rows = {r["method"]: r for r in records(study.db, "table2_features.sql")}
        for method in ("sift", "transfer"):
            distances, correct = study.matches[method]
            assert rows[method]["map"] == pytest.approx(
                _reference_map(distances, correct), abs=1e-12
            )
            assert rows[method]["repeatability"] == pytest.approx(np.nanmean(REPEATABILITY[method]))
            assert rows[method]["mma"] == pytest.approx(0.2)  # NaN of a pair without matches
        assert rows["superpoint"]["map"] is None and rows["superpoint"]["pairs"] == 0

    @pytest.mark.parametrize("seed", [1, 2, 3])
    def test_map_on_random_rankings(self, tmp_path: Path, seed: int) -> None:
        """The mAP query of the SQL files on random ties agrees with the Python function."""
        rng = np.random.default_rng(seed)
        distance = rng.integers(0, 5, 500).astype(float)
        correct = rng.random(500) < 0.2
        con = _views_only()
        con.executemany(
            "INSERT INTO matches VALUES ('m', 'p', ?, ?, ?)",
            [
                (float(d), bool(c), i)
                for i, (d, c) in enumerate(zip(distance, correct, strict=True))
            ],
        )
        con.execute("INSERT INTO features VALUES ('m', 'p', '', 10, 0.5, 0.1, 0.2)")
        got = con.execute("SELECT map FROM method_features WHERE method = 'm'").fetchone()[0]
        assert got == pytest.approx(_reference_map([distance], [correct]), abs=1e-12)

    def test_table4_and_headline(self, study: Study) -> None:
        t4 = records(study.db, "table4_ablation.sql")
        assert {r["method"] for r in t4} == {"transfer"}
        assert [r["success"] for r in t4] == pytest.approx(SUCCESS[("transfer", "weighted")])
        head = {(r["method"], r["pipeline"]): r for r in records(study.db, "headline.sql")}
        assert head[("sift", "classical")]["failures"] == 1
        assert head[("transfer", "classical")]["median_ace"] == pytest.approx(4.75)
        assert ("superpoint", "classical") not in head

    def test_table3_threshold_sweep(self, study: Study, tmp_path: Path) -> None:
        """The learned methods on multipoint's checkpoint, by decreasing threshold."""
        dirs = {}
        for name in ("multipoint", "multipoint_t5e_3", "multipoint_t1_5e_3"):
            dirs[name] = tmp_path / name
            dirs[name].mkdir()
            for file in ("registration.csv", "features.csv", "matches.csv", "method.json"):
                text = (study.dirs["transfer"] / file).read_text()
                (dirs[name] / file).write_text(text.replace("transfer,", f"{name},"))
        db = tmp_path / "r.duckdb"
        build_database(db, dirs, study.params, "a", VIEWS)
        rows = records(db, "table3_threshold.sql")
        assert [(r["method"], r["threshold"]) for r in rows] == [
            ("multipoint", 1.5e-2), ("multipoint_t5e_3", 5e-3), ("multipoint_t1_5e_3", 1.5e-3),
        ]  # fmt: skip
        assert all(r["map"] == rows[0]["map"] and r["pairs"] == 4 for r in rows)
