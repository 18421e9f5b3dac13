"""The second, held-out test set: rendered as synthesize renders, predicted and scored by the
predict and score stages' code (stages second_test and second_test_score on tiny params), its
tables and view in the results database and its table in the report."""

from __future__ import annotations

import csv
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import duckdb
import numpy as np
import pytest
import torch
import yaml

from xspec.data.generate import generate_dataset, generate_test_set
from xspec.data.hdf5 import check_image_file, read_attrs
from xspec.data.split import Split, Subset, write_split
from xspec.evaluation.predict import read_header, read_predictions
from xspec.evaluation.protocol import protocol_pairs
from xspec.evaluation.results import ResultsError, build_database, open_database
from xspec.model.io import save_weights
from xspec.model.network import MultiPoint
from xspec.params import FlightParams, SynthesizeParams, load_params
from xspec.report.exact_tests import holm_adjusted, mcnemar_exact
from xspec.report.intervals import paired_difference
from xspec.report.tables import NOT_RUN, load_paper, render_report

from .conftest import ROOT, tiny_params
from .test_results import make_study

VIEWS = ROOT / "reports/sql/views.sql"
SQL = ROOT / "reports/sql"
PAPER = ROOT / "reports/paper_numbers.yaml"
METHODS = ["sift", "superpoint", "transfer"]  # a baseline, one not run, a learned one


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _stage(name: str, *args: str, cwd: Path) -> str:
    out = subprocess.run(
        [sys.executable, str(ROOT / f"stages/{name}.py"), *args],
        cwd=cwd, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode == 0, f"{name} failed:\n{out.stdout}\n{out.stderr}"
    return out.stdout


def test_rendered_as_synthesize_renders_its_test_flights(tmp_path: Path) -> None:
    """generate_test_set writes the bytes generate_dataset writes for the same test flights."""
    flights = [
        FlightParams(name="a", hour=9.0, split="train", pairs=1),
        FlightParams(name="b", hour=21.0, split="test", pairs=2, haze=0.3),
    ]
    synthesize = SynthesizeParams(seed=5, height=32, width=40, flights=flights)
    generate_dataset(synthesize, tmp_path / "full", workers=1)
    assert generate_test_set(5, 32, 40, flights, tmp_path / "second", workers=1)["test_pairs"] == 2
    assert sorted(p.name for p in (tmp_path / "second").iterdir()) == [
        "test.hdf5", "test_labels.hdf5"
    ]  # fmt: skip
    for name in ("test.hdf5", "test_labels.hdf5"):
        assert _md5(tmp_path / "second" / name) == _md5(tmp_path / "full" / name)


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> dict:
    """The two stages run on tiny params at 96x128 with sift, superpoint (not run) and a tiny
    learned checkpoint on both pipelines."""
    root = tmp_path_factory.mktemp("second_test")
    torch.manual_seed(0)
    checkpoint = root / "transfer.pt"
    save_weights(checkpoint, MultiPoint(width=0.125, descriptor_dim=16))
    raw = tiny_params(synthesize={"height": 96, "width": 128}, augment={"crop": [64, 96]})
    raw["evaluate"]["methods"]["transfer"]["source"] = str(checkpoint)
    raw["second_test"]["methods"] = METHODS
    (root / "params.yaml").write_text(yaml.safe_dump(raw))
    log = _stage(
        "second_test", "--data", "data/second_test", "--predictions",
        "results/second_test/predict", "--workers", "1", cwd=root,
    )  # fmt: skip
    _stage(
        "score", "--second-test", "--predictions", "results/second_test/predict",
        "--out", "results/second_test/score", cwd=root,
    )  # fmt: skip
    return {"root": root, "params": load_params(root / "params.yaml"), "log": log}


def test_stage_renders_the_second_test_set(study: dict) -> None:
    root, params = study["root"], study["params"]
    data = root / "data/second_test"
    assert sorted(p.name for p in data.iterdir()) == ["test.hdf5", "test_labels.hdf5"]
    sizes = check_image_file(data / "test.hdf5", read_values=True)
    assert list(sizes) == ["s01_dawn_00000", "s02_dusk_00000"]
    assert set(sizes.values()) == {(96, 128)}  # synthesize.height x width
    flights = {a["flight"] for a in read_attrs(data / "test.hdf5").values()}
    assert flights == {"s01_dawn", "s02_dusk"}
    second, synth = params.second_test, params.synthesize
    generate_test_set(
        second.seed, synth.height, synth.width, second.flights, root / "again", workers=1
    )
    for name in ("test.hdf5", "test_labels.hdf5"):  # byte-reproducible
        assert _md5(root / "again" / name) == _md5(data / name)


def test_stage_predicts_every_method_on_the_test_protocol(study: dict) -> None:
    root, params = study["root"], study["params"]
    images = root / "data/second_test/test.hdf5"
    subset = Subset(str(images), None, list(check_image_file(images)))
    truth = [p.homography for p in protocol_pairs(subset, params.evaluate)]
    for name in METHODS:
        path = root / f"results/second_test/predict/{name}/predictions.h5"
        header = read_header(path)
        spec = params.evaluate.methods[name]
        assert (header.method, header.kind, header.pipelines) == (name, spec.kind, spec.pipelines)
        pairs = list(read_predictions(path))
        if name == "superpoint":
            assert "no weights file" in header.not_run and not pairs
            assert f"second_test {name}: not run" in study["log"]
            continue
        assert header.not_run == "" and [p.key for p in pairs] == subset.keys
        for p, h in zip(pairs, truth, strict=True):
            np.testing.assert_array_equal(p.homography_gt, h)  # evaluate's seeded homographies
            assert set(p.estimates) == set(spec.pipelines)


def test_stage_predicts_as_the_predict_stage(study: dict, tmp_path: Path) -> None:
    """predict@sift on a split whose test set is the second test set writes the same
    predictions."""
    root = study["root"]
    images = str(root / "data/second_test/test.hdf5")
    subset = Subset(images, None, list(check_image_file(images)))
    write_split(Split("synthetic", subset, subset, subset), tmp_path / "split.json")
    _stage("predict", "--params", str(root / "params.yaml"), "--method", "sift", "--split",
           str(tmp_path / "split.json"), "--out", str(tmp_path / "sift"), cwd=root)  # fmt: skip
    ours = list(read_predictions(root / "results/second_test/predict/sift/predictions.h5"))
    theirs = list(read_predictions(tmp_path / "sift/predictions.h5"))
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_array_equal(a.source.keypoints, b.source.keypoints)
        np.testing.assert_array_equal(a.estimates["classical"].matches,
                                      b.estimates["classical"].matches)  # fmt: skip
        np.testing.assert_array_equal(a.homography_gt, b.homography_gt)


def test_score_stage_scores_the_second_test_methods(study: dict) -> None:
    root, params = study["root"], study["params"]
    scores = root / "results/second_test/score"
    assert sorted(p.name for p in scores.iterdir()) == sorted(METHODS)
    for name in METHODS:
        status = json.loads((scores / name / "method.json").read_text())
        with (scores / name / "registration.csv").open() as f:
            rows = list(csv.DictReader(f))
        if name == "superpoint":
            assert "no weights file" in status["not_run"] and not rows
        else:
            pipelines = params.evaluate.methods[name].pipelines
            assert status == {"not_run": None} and len(rows) == 2 * len(pipelines)


@pytest.fixture(scope="module")
def database(study: dict, tmp_path_factory) -> dict:
    """The hand-written first test set of test_results beside the stages' second one."""
    root = tmp_path_factory.mktemp("db")
    first = make_study(root)
    second = {m: study["root"] / "results/second_test/score" / m for m in METHODS}
    db = root / "both.duckdb"
    counts = build_database(db, first.dirs, study["params"], "abc", VIEWS, second)
    return {"db": db, "first": first, "counts": counts, "params": study["params"]}


def _fetch(db: Path, sql: str) -> list[tuple]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def test_second_test_tables_and_view(database: dict) -> None:
    db, counts = database["db"], database["counts"]
    assert counts["second_test_registration"] == 2 * 1 + 2 * 2  # sift; transfer on two
    assert counts["second_test_methods"] == 3 and counts["registration"] == 12
    methods = _fetch(
        db, "SELECT method, not_run IS NULL FROM second_test_methods ORDER BY position"
    )
    assert methods == [("sift", True), ("superpoint", False), ("transfer", True)]
    columns = {
        t: [r[0] for r in _fetch(db, f"DESCRIBE {t}")]
        for t in (
            "registration",
            "second_test_registration",
            "features",
            "second_test_features",
            "matches",
            "second_test_matches",
            "methods",
            "second_test_methods",
        )  # fmt: skip
    }
    for table in ("registration", "features", "matches", "methods"):
        assert columns[f"second_test_{table}"] == columns[table]
    expected = _fetch(
        db,
        "SELECT method, pipeline, count_if(NOT failed AND ace < 10), count(*) "
        "FROM second_test_registration GROUP BY ALL ORDER BY ALL",
    )
    got = _fetch(
        db,
        "SELECT method, pipeline, successes, pairs FROM second_test_success WHERE eps = 10 "
        "AND pairs > 0 ORDER BY ALL",
    )
    assert got == expected and len(got) == 3
    assert _fetch(db, "SELECT pairs, success FROM second_test_success "
                  "WHERE method = 'superpoint'") == [(0, None)] * 4  # fmt: skip


def test_first_test_set_views_are_unchanged(database: dict) -> None:
    """method_success reads the first test set only: as in a database without the second."""
    first = database["first"]
    view = "SELECT * FROM method_success ORDER BY ALL"
    assert _fetch(database["db"], view) == _fetch(first.db, view)
    assert _fetch(database["db"], "SELECT * FROM method_features ORDER BY ALL") == _fetch(
        first.db, "SELECT * FROM method_features ORDER BY ALL"
    )


def test_results_of_a_method_not_in_second_test_are_an_error(study, tmp_path: Path) -> None:
    first = make_study(tmp_path)
    second = {"orb": study["root"] / "results/second_test/score/sift"}
    with pytest.raises(ResultsError, match=r"\['orb'\] given, but second_test.methods"):
        build_database(tmp_path / "x.duckdb", first.dirs, study["params"], "a", VIEWS, second)


def _report(db: Path) -> str:
    """The report's markdown, rendered from the database ``db``."""
    con = open_database(db)
    try:
        return render_report(con, SQL, load_paper(PAPER))
    finally:
        con.close()


def test_report_table_beside_table_one(database: dict) -> None:
    db = database["db"]
    text = _report(db)
    heading = "## Second test set (held out, used for no choice)"
    assert text.index("## Table I:") < text.index(heading) < text.index("## Table II:")
    section = text[text.index(heading) : text.index("## Table II:")]
    lines = [ln for ln in section.splitlines() if ln.startswith("| ")]
    assert lines[0] == "| pipeline | method | test set | pairs | ACE < 10 px | ACE < 25 px |"
    rows = {tuple(c.strip() for c in ln.split("|")[1:4]): ln for ln in lines[2:]}
    # every method of second_test.methods on each pipeline, both test sets
    assert set(rows) == {
        (p, f"`{m}`", t)
        for m in METHODS
        for p in database["params"].evaluate.methods[m].pipelines
        for t in ("first", "second (held out)")
    }
    for (method, pipeline), successes in {
        (m, p): n
        for m, p, n in _fetch(
            db,
            "SELECT method, pipeline, count_if(NOT failed AND ace < 10) "
            "FROM second_test_registration GROUP BY ALL",
        )
    }.items():
        cell = rows[(pipeline, f"`{method}`", "second (held out)")].split("|")[5].strip()
        assert cell.startswith(f"{successes}/2 = ") and "[" in cell  # with its interval
    first = rows[("classical", "`sift`", "first")].split("|")
    assert first[4].strip() == "4" and first[5].strip().startswith("2/4 = 0.500 [")  # test_results
    assert "not run" in rows[("classical", "`superpoint`", "second (held out)")]
    assert (
        "`second_test.seed` = 4" in section and "`s01_dawn` (6.5 h, haze 0.3, 1 pairs)" in section
    )


def test_report_paired_differences_on_the_second_test_set(database: dict) -> None:
    """The first set's comparisons whose two methods are in second_test.methods, repeated on
    the second set's pairs: each cell is paired_difference of second_test_registration."""
    db = database["db"]
    text = _report(db)
    heading = "## Paired differences on the second test set"
    section = text[text.index(heading) : text.index("## Summary")]
    rows = {
        cells[1]: cells[2:]
        for cells in (
            [c.strip() for c in ln.strip("|").split("|")]
            for ln in section.splitlines()[4:]
            if ln.startswith("| ")
        )
    }
    assert set(rows) == {"`superpoint` − `sift`", "`transfer` − `sift`"}  # both in METHODS
    eps = database["params"].evaluate.thresholds.success_px
    assert rows["`superpoint` − `sift`"] == [NOT_RUN] * (1 + len(eps))
    cells = []
    for e in eps:
        ok = {
            m: [
                bool(x)
                for (x,) in _fetch(
                    db,
                    f"SELECT NOT failed AND ace < {e} FROM second_test_registration "
                    f"WHERE method = '{m}' AND pipeline = 'classical' ORDER BY pair",
                )
            ]
            for m in ("transfer", "sift")
        }
        d = paired_difference(np.array(ok["transfer"]), np.array(ok["sift"]))
        cells.append((d, mcnemar_exact(d.wins, d.losses)))
    holm = holm_adjusted([p for _, p in cells])  # the family: this table's tested cells
    expected = ["2"] + [
        f"{d.difference:+.3f} [{d.low:+.3f}, {d.high:+.3f}] ({d.wins}:{d.losses}) p {p:.3f}, "
        f"Holm {h:.3f}"
        for (d, p), h in zip(cells, holm, strict=True)
    ]
    assert rows["`transfer` − `sift`"] == expected
    first = text[text.index("## Paired differences in success") : text.index(heading)]
    assert "| classical | `transfer` − `sift` | 4 |" in first  # the first set's own pairs
