"""The results database: schema, loading from the evaluate CSV files, errors, mAP in SQL."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import duckdb
import numpy as np
import pytest

from xspec.evaluation.predict import PairPrediction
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
    score,
    write_rows,
)
from xspec.methods.base import Features
from xspec.params import EvalThresholds, Params, read_yaml, validate_params
from xspec.registration.interface import Estimate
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
    # per method: per pair distances, correct (source -> target), correct_source (target ->
    # source) and the ground-truth correspondences (n_gt_source, n_gt_target)
    matches: dict[str, tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]]
    n_gt: dict[str, tuple[int, int]]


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


# In the default's params but not the tiny e2e study's (each is one more DVC stage there).
FULL_ONLY = {
    "finetune": ("transfer_corner", "transfer_frobenius"),
    "evaluate": ("transfer_corner", "transfer_frobenius", "multipoint_t1_5e_3"),
}


def _params(root: Path, checkpoint: Path | None) -> Params:
    """The tiny params with the default's combined task losses and its third detection
    threshold, so that Tables III and IV have every row kind."""
    raw = tiny_params()
    default = read_yaml(ROOT / "params.yaml")
    for name in FULL_ONLY["finetune"]:
        raw["finetune"]["variants"][name] = default["finetune"]["variants"][name]
    for name in FULL_ONLY["evaluate"]:
        raw["evaluate"]["methods"][name] = default["evaluate"]["methods"][name]
    methods = raw["evaluate"]["methods"]
    if checkpoint is not None:
        methods["transfer"]["source"] = str(checkpoint)
    return validate_params(raw, root / "params.yaml")


def make_study(root: Path, checkpoint: Path | None = None) -> Study:
    """sift (classical), transfer (classical + weighted), superpoint (not run)."""
    rng = np.random.default_rng(0)
    dirs, matches, n_gt = {}, {}, {}
    for method in ("sift", "transfer", "superpoint"):
        rows = Rows()
        dist_all, corr_all, corr_src_all, gt = [], [], [], [0, 0]
        for (m, pipeline), aces in ACE.items():
            if m == method:
                rows.registration += [
                    _registration(m, pipeline, p, a) for p, a in zip(PAIRS, aces, strict=True)
                ]
        if method != "superpoint":
            for i, pair in enumerate(PAIRS):
                n = 0 if i == 0 else 30
                # integer distances: many ties, broken by file order as Python's stable sort
                distance = rng.integers(0, 8, n).astype(float)
                correct = rng.random(n) < 0.3
                correct_source = correct ^ (rng.random(n) < 0.1)  # the frames disagree at times
                gt_s, gt_t = 12 + int(correct.sum()), 15 + int(correct_source.sum())
                gt[0] += gt_s
                gt[1] += gt_t
                rows.features.append(
                    {"method": method, "pair": pair, "flight": "e01_noon",
                     "n_keypoints": 100.0 + i, "repeatability": REPEATABILITY[method][i],
                     "matching_score": 0.1, "mma": math.nan if i == 0 else 0.2,
                     "n_gt_source": gt_s, "n_gt_target": gt_t}
                )  # fmt: skip
                dist_all.append(distance)
                corr_all.append(correct)
                corr_src_all.append(correct_source)
                rows.matches += [
                    {"method": method, "pair": pair, "distance": d, "correct": bool(c),
                     "correct_source": bool(cs)}
                    for d, c, cs in zip(distance, correct, correct_source, strict=True)
                ]  # fmt: skip
        not_run = "superpoint: no weights file given" if method == "superpoint" else ""
        dirs[method] = root / "results" / method
        write_rows(rows, dirs[method], not_run)
        matches[method] = (dist_all, corr_all, corr_src_all)
        n_gt[method] = (gt[0], gt[1])
    params = _params(root, checkpoint)
    db = root / "results.duckdb"
    build_database(db, dirs, params, "abc123", VIEWS)
    return Study(root, dirs, params, db, matches, n_gt)


def _reference_ap(ranked: np.ndarray, n_gt: int) -> float:
    """One direction's AP, step by step as MultiPoint's compute_descriptor_metrics and
    compute_mAP (ethz-asl/multipoint, multipoint/utils/evaluation.py): ``ranked`` (M,) bool,
    the correctness of the matches by ascending distance; precision-recall points with recall
    over ``n_gt`` (0 / 0 reads 1, as their div0), the curve closed by (0, 0) and (1, 0),
    precision interpolated as the maximum at any larger recall, area = sum of precision times
    the recall steps."""
    hits = np.cumsum(ranked)
    recall = hits / n_gt if n_gt else np.where(hits == 0, 1.0, 0.0)
    precision = hits / np.arange(1, len(ranked) + 1)
    recall = np.concatenate([[0.0], recall, [1.0]])
    precision = np.concatenate([[0.0], precision, [0.0]])
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    return float(np.sum(precision[1:] * np.diff(recall)))


def _reference_map(
    distances: list[np.ndarray],
    correct: list[np.ndarray],
    correct_source: list[np.ndarray],
    n_gt: tuple[int, int],
) -> float:
    """The test's oracle of the views' mAP: all pairs' matches pooled, ranked by ascending
    distance (ties in file order), the mean of the two directions' AP."""
    order = np.argsort(np.concatenate(distances), kind="stable")
    ap_st = _reference_ap(np.concatenate(correct).astype(bool)[order], n_gt[0])
    ap_ts = _reference_ap(np.concatenate(correct_source).astype(bool)[order], n_gt[1])
    return (ap_st + ap_ts) / 2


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
        n_matches = sum(len(d) for ds, *_ in study.matches.values() for d in ds)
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

    def test_map_of_a_hand_computed_ranking(self) -> None:
        """Ranked by distance, source -> target: correct, wrong, correct, wrong of 4
        correspondences: precision 1, 1/2, 2/3, 1/2 -> AP = (1 + 2/3) / 4; target -> source:
        wrong, correct, correct, correct of 3: precision 0, 1/2, 2/3, 3/4, interpolated 3/4 at
        ranks 2 and 3 -> AP = (3/4 + 3/4 + 3/4) / 3 = 3/4; mAP = (5/12 + 3/4) / 2 = 7/12."""
        con = _views_only()
        con.executemany(
            "INSERT INTO matches VALUES ('m', 'p', ?, ?, ?, ?)",
            [(0.3, True, True, 0), (0.1, True, False, 1), (0.4, False, True, 2),
             (0.2, False, True, 3)],
        )  # fmt: skip
        con.execute("INSERT INTO features VALUES ('m', 'p', '', 10, 0.5, 0.1, 0.2, 4, 3)")
        got = con.execute("SELECT map FROM method_features WHERE method = 'm'").fetchone()[0]
        assert got == pytest.approx(7 / 12, abs=1e-12)

    def test_map_without_correct_matches_or_without_matches_is_zero(self) -> None:
        """MultiPoint's curve ends at (recall 1, precision 0): no correct match, no match at
        all and no correspondence all give an area of 0."""
        con = _views_only()
        con.executemany(
            "INSERT INTO matches VALUES ('wrong', 'p', ?, false, false, ?)", [(0.1, 0), (0.2, 1)]
        )
        for method, n_gt in (("wrong", 5), ("none", 5), ("empty", 0)):
            con.execute(
                f"INSERT INTO features VALUES ('{method}', 'p', '', 10, 0.5, 0.1, 0.2, "
                f"{n_gt}, {n_gt})"
            )
        got = dict(con.execute("SELECT method, map FROM method_features").fetchall())
        assert got == {"wrong": 0.0, "none": 0.0, "empty": 0.0}

    def test_map_equals_the_reference(self, study: Study) -> None:
        rows = {r["method"]: r for r in records(study.db, "table2_features.sql")}
        for method in ("sift", "transfer"):
            assert rows[method]["map"] == pytest.approx(
                _reference_map(*study.matches[method], study.n_gt[method]), abs=1e-12
            )
            assert rows[method]["repeatability"] == pytest.approx(np.nanmean(REPEATABILITY[method]))
            assert rows[method]["mma"] == pytest.approx(0.2)  # NaN of a pair without matches
        assert rows["superpoint"]["map"] is None and rows["superpoint"]["pairs"] == 0

    @pytest.mark.parametrize("seed", [1, 2, 3])
    def test_map_on_random_rankings(self, seed: int) -> None:
        """The view's mAP on random ties and three pairs agrees with the step-by-step oracle."""
        rng = np.random.default_rng(seed)
        con = _views_only()
        distances, correct, correct_source, n_gt, idx = [], [], [], [0, 0], 0
        for pair in ("a", "b", "c"):
            n = int(rng.integers(50, 200))
            d = rng.integers(0, 5, n).astype(float)
            c = rng.random(n) < 0.2
            cs = c ^ (rng.random(n) < 0.1)
            gt = (int(c.sum() + rng.integers(0, 40)), int(cs.sum() + rng.integers(0, 40)))
            con.executemany(
                f"INSERT INTO matches VALUES ('m', '{pair}', ?, ?, ?, ?)",
                [(float(x), bool(y), bool(z), idx + i)
                 for i, (x, y, z) in enumerate(zip(d, c, cs, strict=True))],
            )  # fmt: skip
            con.execute(
                f"INSERT INTO features VALUES ('m', '{pair}', '', 10, 0.5, 0.1, 0.2, "
                f"{gt[0]}, {gt[1]})"
            )
            idx += n
            distances.append(d)
            correct.append(c)
            correct_source.append(cs)
            n_gt = [n_gt[0] + gt[0], n_gt[1] + gt[1]]
        got = con.execute("SELECT map FROM method_features WHERE method = 'm'").fetchone()[0]
        expected = _reference_map(distances, correct, correct_source, (n_gt[0], n_gt[1]))
        assert got == pytest.approx(expected, abs=1e-12)

    def test_table4_and_headline(self, study: Study) -> None:
        t4 = records(study.db, "table4_ablation.sql")
        assert {r["method"] for r in t4} == {"transfer"}
        assert [r["success"] for r in t4] == pytest.approx(SUCCESS[("transfer", "weighted")])
        head = {(r["method"], r["pipeline"]): r for r in records(study.db, "headline.sql")}
        assert head[("sift", "classical")]["failures"] == 1
        assert head[("transfer", "classical")]["median_ace"] == pytest.approx(4.75)
        assert ("superpoint", "classical") not in head

    def test_ablation_groups_follow_params(self, study: Study, tmp_path: Path) -> None:
        """Table IV's groups come from finetune.variants: one per init with a task-loss
        variant, its reference the first variant without one, in params order."""
        raw = tiny_params()
        variants = raw["finetune"]["variants"]
        raw["pretrain"]["variants"]["xf"] = {"architecture": "xfeat", "weighted_detector": True}
        variants["xf_base"] = {"init": "xf", "loss": {"descriptor": 1.0}}
        variants["xf_transfer"] = {"init": "xf", "loss": {"transfer": 1.0}}
        for name in ("xf_base", "xf_transfer"):
            raw["evaluate"]["methods"][name] = {
                "kind": "learned", "source": f"models/finetune/{name}.pt", "pipelines": ["weighted"]
            }  # fmt: skip
        raw["evaluate"]["methods"]["xf"] = {
            "kind": "learned",
            "source": "models/pretrain/xf.pt",
            "pipelines": ["weighted"],
        }  # the pretrained start is a method: its variants are compared with it too
        params = validate_params(raw)
        xf_dir = tmp_path / "xf"  # the start's results: transfer's rows under its name
        xf_dir.mkdir()
        for file in ("registration.csv", "features.csv", "matches.csv", "method.json"):
            text = (study.dirs["transfer"] / file).read_text()
            (xf_dir / file).write_text(text.replace("transfer,", "xf,"))
        db = tmp_path / "r.duckdb"
        build_database(db, {**study.dirs, "xf": xf_dir}, params, "a", VIEWS)
        rows = fetch(db, "SELECT init, method, task_loss, reference, weighted FROM ablation "
                         "ORDER BY group_position, variant_position")  # fmt: skip
        inits = [r[0] for r in rows]
        assert inits == sorted(inits, key=inits.index)  # each group in one block
        xf = [r for r in rows if r[0] == "xf"]
        assert xf == [("xf", "xf_base", False, "xf_base", False),
                      ("xf", "xf_transfer", True, "xf_base", False)]  # fmt: skip
        assert "multipoint" not in inits  # no task-loss variant: not an ablation
        comparisons = records(db, "paired_comparisons.sql")
        pairs = [(c["pipeline"], c["method"], c["reference"]) for c in comparisons]
        assert ("weighted", "xf_transfer", "xf_base") in pairs
        assert ("weighted", "xf_transfer", "xf") in pairs  # against its start
        assert ("weighted", "xf_base", "xf") not in pairs  # only task-loss variants
        assert not any(r == "multipoint_w" for _, _, r in pairs)  # not a method: no row
        family = {(c["method"], c["reference"]): c["family"] for c in comparisons}
        assert family[("xf_transfer", "xf")] == family[("xf_transfer", "xf_base")] == "table4"
        assert family[("transfer", "sift")] == "table1"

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


def _prediction(
    key: str, h: np.ndarray, kp_s: list, kp_t: list, matches: list[tuple[int, int, float]]
) -> PairPrediction:
    """A classical-pipeline prediction of one pair: keypoints, (source, target, distance)
    matches in file order, the ground truth as the estimate."""

    def features(kp: list) -> Features:
        kp = np.array(kp, np.float32)
        return Features(kp, np.ones(len(kp), np.float32), np.zeros((len(kp), 2), np.float32))

    m = np.array([(s, t) for s, t, _ in matches], np.int64)
    src, dst = np.array(kp_s, np.float32)[m[:, 0]], np.array(kp_t, np.float32)[m[:, 1]]
    estimate = Estimate(
        h, "", src, dst, np.ones(len(m), bool), m, np.array([d for *_, d in matches])
    )
    return PairPrediction(
        key, "e01_noon", (128, 128), h, features(kp_s), features(kp_t),
        {"classical": estimate}, seconds={"classical": 0.0},
    )  # fmt: skip


class TestMultiPointMap:
    def test_hand_computed_keypoints_to_view(self, tmp_path: Path) -> None:
        """Keypoints -> score -> CSV -> database -> method_features.map, worked out by hand.

        correct_px = 3. Pair A: H = diag(2, 2, 1) (target = 2 x source), so an error of e
        target px is e / 2 source px.
          source s0 (10,10) s1 (20,10) s2 (10,30) s3 (30,30) s4 (40,40);
          H s  ->   (20,20)    (40,20)    (20,60)    (60,60)    (80,80)
          target t0 (20,20) t1 (44,20) t2 (20,62) t3 (80,80) t4 (100,10);
          H^-1 t ->  (10,10)    (22,10)    (10,31)    (40,40)    (50,5).
          Ground truth s -> t (a target detection within 3 px of H s): s0 (t0, 0 px),
          s2 (t2, 2 px), s4 (t3, 0 px); not s1 (t1 is 4 px off), not s3 -> n_gt_source = 3.
          t -> s (a source detection within 3 px of H^-1 t): t0 (s0), t1 (s1, 2 px),
          t2 (s2, 1 px), t3 (s4); not t4 -> n_gt_target = 4.
          Matches (s, t, distance): (s0,t0,0.1) correct both ways; (s1,t1,0.3) wrong s -> t
          (4 target px) but correct t -> s (2 source px); (s2,t2,0.4) correct both;
          (s3,t3,0.2) wrong both (28 and 14 px). s4 is a correspondence nobody matched.
        Pair B: H = identity; source u0 (10,10) u1 (50,50), target v0 (10,11) v1 (70,70);
          matches (u0,v0,0.35) correct both, (u1,v1,0.15) wrong both; n_gt = 1 each way.

        Pooled ranking by distance: 0.1 A ok/ok, 0.15 B no/no, 0.2 A no/no, 0.3 A no/ok,
        0.35 B ok/ok, 0.4 A ok/ok (s -> t / t -> s).
          s -> t, N = 3 + 1 = 4: correct at ranks 1, 5, 6; precision@k = 1, 1/2, 1/3, 1/4,
          2/5, 1/2; interpolated (max at a rank >= k): 1 at rank 1, 1/2 at 5 and 6;
          AP = (1 + 1/2 + 1/2) / 4 = 1/2.
          t -> s, N = 4 + 1 = 5: correct at 1, 4, 5, 6; precision 1, 1/2, 1/3, 1/2, 3/5, 2/3;
          interpolated 1, then 2/3 at 4, 5 and 6; AP = (1 + 3 * 2/3) / 5 = 3/5.
          mAP = (1/2 + 3/5) / 2 = 11/20.
        What the other readings would give: the old view (s -> t, recall over the 3 correct
        matches, no interpolation) (1 + 2/5 + 1/2) / 3 = 19/30; no interpolation
        (0.475 + 0.553) / 2 = 0.514; per-pair APs averaged (0.5625 + 0.5) / 2 = 0.53125.
        """
        scale = np.diag([2.0, 2.0, 1.0])
        pair_a = _prediction(
            "e01_noon_00000", scale,
            [(10, 10), (20, 10), (10, 30), (30, 30), (40, 40)],
            [(20, 20), (44, 20), (20, 62), (80, 80), (100, 10)],
            [(0, 0, 0.1), (1, 1, 0.3), (2, 2, 0.4), (3, 3, 0.2)],
        )  # fmt: skip
        pair_b = _prediction(
            "e01_noon_00001", np.eye(3), [(10, 10), (50, 50)], [(10, 11), (70, 70)],
            [(0, 0, 0.35), (1, 1, 0.15)],
        )  # fmt: skip
        rows = score("sift", [pair_a, pair_b], EvalThresholds(correct_px=3.0))
        assert [(r["n_gt_source"], r["n_gt_target"]) for r in rows.features] == [(3, 4), (1, 1)]
        assert [(m["correct"], m["correct_source"]) for m in rows.matches] == [
            (True, True), (False, True), (True, True), (False, False),
            (True, True), (False, False),
        ]  # fmt: skip
        write_rows(rows, tmp_path / "sift")
        db = tmp_path / "r.duckdb"
        build_database(db, {"sift": tmp_path / "sift"}, _params(tmp_path, None), "a", VIEWS)
        (got,) = fetch(db, "SELECT map FROM method_features WHERE method = 'sift'")[0]
        assert got == pytest.approx(11 / 20, abs=1e-12)

    def test_threshold_is_correct_px(self) -> None:
        """The correspondences and both correctness flags follow evaluate.thresholds.correct_px:
        at 5 px pair A's s1 -> t1 (4 target px) is correct and s1 a correspondence."""
        pair = _prediction(
            "e01_noon_00000", np.diag([2.0, 2.0, 1.0]), [(10, 10), (20, 10)],
            [(20, 20), (44, 20)], [(0, 0, 0.1), (1, 1, 0.3)],
        )  # fmt: skip
        rows = score("sift", [pair], EvalThresholds(correct_px=5.0, repeatability_px=1.0))
        assert (rows.features[0]["n_gt_source"], rows.features[0]["n_gt_target"]) == (2, 2)
        assert all(m["correct"] and m["correct_source"] for m in rows.matches)


def test_full_disk_names_the_database_not_a_csv(study: Study, full_disk: Path) -> None:
    """A real full disk (tmpfs): one error naming the database and the OS reason; no file
    left beside the earlier database, which stays as it was."""
    from xspec.atomic import WriteError

    from .conftest import fill_disk

    db = full_disk / "results.duckdb"
    db.write_bytes(b"earlier")
    fill_disk(full_disk)
    with pytest.raises(WriteError) as err:
        build_database(db, study.dirs, study.params, "a", VIEWS)
    assert str(err.value) == f"cannot write {db}: No space left on device"
    assert "CSV" not in str(err.value)
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler", "results.duckdb"]
    assert db.read_bytes() == b"earlier"
