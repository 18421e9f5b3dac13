"""The report: bootstrap intervals, markdown tables with the paper's numbers, headline metrics,
`xspec query`, and the figures."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from xspec.cli import main
from xspec.data.hdf5 import PairWriter
from xspec.evaluation.results import ResultsError, open_database
from xspec.model.io import save_weights
from xspec.model.network import MultiPoint
from xspec.report.bootstrap import bootstrap_ci
from xspec.report.figures import ace_boxplot, success_curves
from xspec.report.overlays import alignment_overlays, matches_figure, overlay
from xspec.report.tables import (
    NOT_RUN,
    headline_metrics,
    load_paper,
    render_report,
    success_intervals,
    write_report,
)

from .conftest import ROOT
from .test_results import H_GT, PAIRS, SUCCESS, Study, make_study, records

PAPER = ROOT / "reports/paper_numbers.yaml"
SQL = ROOT / "reports/sql"


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Study:
    """The hand-written results, with transfer's checkpoint a random tiny network and the test
    pairs in an HDF5 file (64x80, a smooth random scene per pair)."""
    root = tmp_path_factory.mktemp("report")
    torch.manual_seed(0)
    checkpoint = root / "transfer.pt"
    save_weights(checkpoint, MultiPoint(width=0.125, descriptor_dim=16))
    rng = np.random.default_rng(0)
    with PairWriter(root / "test.hdf5", root / "test_labels.hdf5") as w:
        for key in PAIRS:
            base = rng.random((8, 10))
            scene = np.kron(base, np.ones((8, 8))) * 0.7 + rng.random((64, 80)) * 0.3
            w.write(key, scene, 1.0 - scene, np.zeros((0, 2), np.int64), {"flight": "e01_noon"})
    study = make_study(root, checkpoint)
    _write_predictions(study, root / "predict")
    return study


def _write_predictions(study: Study, folder: Path) -> None:
    """Predictions of sift and transfer on the study's pairs (warped by its H_GT), for the
    matches figure; the not-run superpoint gets a file that says so."""
    from xspec.evaluation.predict import predict_pair, write_predictions
    from xspec.evaluation.protocol import read_protocol_pair
    from xspec.methods.registry import build_method
    from xspec.registration.interface import build_pipelines

    evaluate = study.params.evaluate
    pairs = [read_protocol_pair(study.root / "test.hdf5", k, H_GT, "thermal") for k in PAIRS]
    for name in ("sift", "transfer"):
        spec = evaluate.methods[name]
        method = build_method(name, spec, evaluate.fast_inference)
        pipelines = build_pipelines(spec.pipelines, evaluate)
        predictions = [predict_pair(method, pipelines, pair) for pair in pairs]
        write_predictions(folder / name / "predictions.h5", name, spec.kind, spec.pipelines,
                          predictions)  # fmt: skip
    write_predictions(folder / "superpoint" / "predictions.h5", "superpoint", "superpoint",
                      ["classical"], [], not_run="no weights")  # fmt: skip


class TestBootstrap:
    def test_deterministic_and_contains_the_estimate(self) -> None:
        success = np.random.default_rng(3).random(40) < 0.3
        low, high = bootstrap_ci(success, seed=0)
        assert (low, high) == bootstrap_ci(success, seed=0)
        assert low <= success.mean() <= high and low < high
        assert bootstrap_ci(success, seed=1) != (low, high)

    def test_degenerate(self) -> None:
        assert bootstrap_ci(np.zeros(10, bool), seed=0) == (0.0, 0.0)
        assert all(np.isnan(bootstrap_ci(np.zeros(0, bool), seed=0)))

    def test_level_widens(self) -> None:
        success = np.arange(50) % 3 == 0
        lo90, hi90 = bootstrap_ci(success, 0, level=0.9)
        lo99, hi99 = bootstrap_ci(success, 0, level=0.99)
        assert lo99 <= lo90 and hi90 <= hi99


class TestTables:
    def test_intervals_of_every_success_rate(self, study: Study) -> None:
        intervals = success_intervals(records(study.db, "pair_success.sql"), seed=0)
        for (method, pipeline), rates in SUCCESS.items():
            for eps, rate in zip((2.0, 5.0, 10.0, 25.0), rates, strict=True):
                low, high = intervals[(method, pipeline, eps)]
                assert low <= rate <= high
        assert not any(k[0] == "superpoint" for k in intervals)

    def test_report_has_ours_paper_and_not_run(self, study: Study) -> None:
        con = open_database(study.db)
        try:
            text = render_report(con, SQL, load_paper(PAPER))
        finally:
            con.close()
        lines = text.splitlines()
        sift = next(line for line in lines if line.startswith("| classical | `sift` | ours |"))
        assert "| 4 | 0.250 [" in sift
        paper_sift = lines[lines.index(sift) + 1]
        assert "SIFT | paper, real MultiPoint data | 4391 | 0.0608 | 0.210 | 0.276 | 0.322" in (
            paper_sift
        )
        superpoint = [line for line in lines if "`superpoint` | ours | not run" in line]
        assert len(superpoint) == 2  # Table I and Table II
        for line in superpoint:
            cells = [c.strip() for c in line.strip("|").split("|")][3:]
            assert cells and all(c == NOT_RUN for c in cells), line
        assert "- `superpoint` not run: superpoint: no weights file given" in text
        weighted = next(line for line in lines if line.startswith("| weighted | `superpoint`"))
        assert "not evaluated" in weighted  # the paper's row, without one of ours
        assert "## Table IV" in text and "Base+Transfer (Ours)" in text

    def test_headline_metrics_omit_not_run(self, study: Study) -> None:
        metrics = headline_metrics(records(study.db, "table1_success.sql"))
        assert set(metrics) == {"sift", "transfer"}
        assert metrics["transfer"]["weighted"] == pytest.approx(
            dict(zip(["success@2", "success@5", "success@10", "success@25"],
                     SUCCESS[("transfer", "weighted")], strict=True))
        )  # fmt: skip

    def test_write_report(self, study: Study, tmp_path: Path) -> None:
        tables, metrics = tmp_path / "tables.md", tmp_path / "m/report.json"
        write_report(study.db, SQL, PAPER, tables, metrics)
        assert tables.read_text().startswith("# Results")
        assert json.loads(metrics.read_text())["sift"]["classical"]["success@2"] == 0.25

    def test_bad_paper_file(self, tmp_path: Path) -> None:
        bad = tmp_path / "paper.yaml"
        bad.write_text("label: x\n")
        with pytest.raises(ResultsError, match="paper.yaml: not a paper-numbers file"):
            load_paper(bad)


class TestQueryCommand:
    SQL = "SELECT method, pipeline, ace FROM registration WHERE method = 'sift' ORDER BY pair"

    def test_table(self, study: Study, capsys) -> None:
        assert main(["query", self.SQL, "--db", str(study.db)]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0].split() == ["method", "pipeline", "ace"]
        assert out[4].split() == ["sift", "classical", "inf"] and out[-1] == "(4 rows)"

    def test_csv(self, study: Study, capsys) -> None:
        assert main(["query", self.SQL, "--db", str(study.db), "--format", "csv"]) == 0
        rows = list(csv.reader(io.StringIO(capsys.readouterr().out)))
        assert rows[0] == ["method", "pipeline", "ace"] and rows[1] == ["sift", "classical", "1.0"]

    def test_json(self, study: Study, capsys) -> None:
        assert main(["query", self.SQL, "--db", str(study.db), "--format", "json"]) == 0
        data = json.loads(capsys.readouterr().out)
        assert [r["ace"] for r in data] == [1.0, 3.0, None, 30.0]  # inf: null, strict JSON

    def test_sql_file(self, study: Study, capsys) -> None:
        sql = str(SQL / "headline.sql")
        assert main(["query", "--file", sql, "--db", str(study.db), "--format", "json"]) == 0
        assert {r["method"] for r in json.loads(capsys.readouterr().out)} == {"sift", "transfer"}

    def test_bad_query_exits_2_with_duckdb_message(self, study: Study, capsys) -> None:
        assert main(["query", "SELECT nope FROM registration", "--db", str(study.db)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: query failed:") and "nope" in err

    def test_read_only(self, study: Study, capsys) -> None:
        assert main(["query", "DELETE FROM registration", "--db", str(study.db)]) == 2
        assert "read-only" in capsys.readouterr().err

    def test_missing_database(self, tmp_path: Path, capsys) -> None:
        assert main(["query", "SELECT 1", "--db", str(tmp_path / "x.duckdb")]) == 2
        assert "x.duckdb: no results database" in capsys.readouterr().err


class TestFigures:
    def test_overlay_colours(self) -> None:
        rectified, recovered = np.zeros((2, 3)), np.ones((2, 3))
        rgb = overlay(rectified, recovered)
        assert rgb.shape == (2, 3, 3) and (rgb[..., 0] == 1).all() and (rgb[..., 1] == 0).all()

    def test_figures_are_written(self, study: Study, tmp_path: Path) -> None:
        con = open_database(study.db)
        try:
            paths = [
                ace_boxplot(con, tmp_path / "ace.png"),
                success_curves(con, tmp_path / "curves.png"),
                alignment_overlays(con, study.root / "test.hdf5", "thermal", tmp_path / "ov.png"),
                matches_figure(
                    con, study.root / "test.hdf5", study.root / "predict", "thermal",
                    ["sift", "transfer", "superpoint"], tmp_path / "matches.png",
                ),
            ]  # fmt: skip
        finally:
            con.close()
        for path in paths:
            assert path.is_file() and path.stat().st_size > 5_000, path
