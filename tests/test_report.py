"""The report: Clopper–Pearson and paired-difference intervals, markdown tables with the paper's
numbers, the paired differences, headline metrics, `xspec query`, and the figures."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from xspec.cli import main
from xspec.data.hdf5 import PairWriter
from xspec.evaluation.results import ResultsError, build_database, open_database
from xspec.evaluation.score import Rows, write_rows
from xspec.model.io import save_weights
from xspec.model.network import MultiPoint
from xspec.report.figures import ace_boxplot, success_curves
from xspec.report.intervals import clopper_pearson, paired_difference
from xspec.report.overlays import alignment_overlays, matches_figure, overlay
from xspec.report.tables import (
    NOT_EVALUATED,
    NOT_RUN,
    headline_metrics,
    interval_coverage,
    load_paper,
    paired_table,
    render_report,
    write_report,
)

from .conftest import ROOT
from .test_results import (
    H_GT,
    INF,
    PAIRS,
    SUCCESS,
    VIEWS,
    Study,
    _registration,
    make_study,
    records,
)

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


Z2 = 1.959963984540054**2  # z_{0.975} squared


class TestClopperPearson:
    def test_no_success_of_48(self) -> None:
        low, high = clopper_pearson(0, 48)
        assert low == 0.0
        assert high == pytest.approx(1.0 - 0.025 ** (1 / 48), abs=1e-12)  # 0.07397...
        assert f"{high:.4f}" == "0.0740"

    def test_all_48(self) -> None:
        low, high = clopper_pearson(48, 48)
        assert high == 1.0 and low == pytest.approx(0.025 ** (1 / 48), abs=1e-12)  # 0.92603

    def test_12_of_48(self) -> None:
        # beta quantiles: Beta(12, 37) at 0.025 and Beta(13, 36) at 0.975
        assert clopper_pearson(12, 48) == pytest.approx((0.136372, 0.395959), abs=1e-6)

    def test_level_widens_and_bad_input(self) -> None:
        lo90, hi90 = clopper_pearson(12, 48, level=0.9)
        lo99, hi99 = clopper_pearson(12, 48, level=0.99)
        assert lo99 < lo90 < 0.25 < hi90 < hi99
        assert all(math.isnan(x) for x in clopper_pearson(0, 0))
        with pytest.raises(ValueError, match="level"):
            clopper_pearson(1, 4, level=1.0)


def _outcomes(wins: int, losses: int, both: int, neither: int) -> tuple[np.ndarray, np.ndarray]:
    """Paired outcomes (method, reference) with the given cells of the 2x2 table."""
    method = [True] * wins + [False] * losses + [True] * both + [False] * neither
    reference = [False] * wins + [True] * losses + [True] * both + [False] * neither
    return np.array(method), np.array(reference)


class TestPairedDifference:
    def test_identical_methods(self) -> None:
        success = np.arange(48) % 3 == 0
        d = paired_difference(success, success)
        assert (d.difference, d.wins, d.losses, d.pairs) == (0.0, 0, 0, 48)
        # no discordant pair: +-z^2 / (n + z^2), not [0, 0]
        assert d.low == pytest.approx(-Z2 / (48 + Z2), abs=1e-9)
        assert d.high == pytest.approx(Z2 / (48 + Z2), abs=1e-9)  # 0.0741

    def test_wins_on_every_pair(self) -> None:
        d = paired_difference(np.ones(48, bool), np.zeros(48, bool))
        assert (d.difference, d.high, d.wins, d.losses) == (1.0, 1.0, 48, 0)
        assert d.low == pytest.approx((48 - Z2) / (48 + Z2), abs=1e-9)  # 0.852
        mirrored = paired_difference(np.zeros(48, bool), np.ones(48, bool))
        assert (mirrored.low, mirrored.high) == pytest.approx((-1.0, -d.low), abs=1e-9)

    def test_worked_example(self) -> None:
        # Bentur et al. (2009) airway data, the paired example of Fagerland, Lydersen and Laake
        # (2014): 1 and 7 discordant pairs of 21; Tango's interval -0.517 to -0.026.
        d = paired_difference(*_outcomes(wins=1, losses=7, both=1, neither=12))
        assert d.difference == pytest.approx(-6 / 21)
        assert (d.low, d.high) == pytest.approx((-0.517232, -0.026003), abs=1e-6)

    def test_excludes_zero_where_mcnemar_rejects(self) -> None:
        # McNemar's z = (w - l) / sqrt(w + l): 6 / sqrt(6) = 2.45 > 1.96; 4 / sqrt(6) = 1.63
        assert paired_difference(*_outcomes(6, 0, 10, 32)).low > 0.0
        d = paired_difference(*_outcomes(5, 1, 10, 32))
        assert d.low < 0.0 < d.high and d.difference == pytest.approx(4 / 48)

    def test_concordant_pairs_do_not_move_the_difference(self) -> None:
        # same discordant pairs, different concordant ones: same difference, and the interval
        # depends on n only
        a = paired_difference(*_outcomes(3, 1, 0, 44))
        b = paired_difference(*_outcomes(3, 1, 44, 0))
        assert (a.difference, a.low, a.high) == pytest.approx((b.difference, b.low, b.high))

    def test_bad_input(self) -> None:
        with pytest.raises(ValueError, match="differ in length"):
            paired_difference(np.ones(3, bool), np.ones(4, bool))
        d = paired_difference(np.zeros(0, bool), np.zeros(0, bool))
        assert d.pairs == 0 and math.isnan(d.difference) and math.isnan(d.low)


class TestTables:
    def test_clopper_pearson_in_table1(self, study: Study) -> None:
        con = open_database(study.db)
        try:
            text = render_report(con, SQL, load_paper(PAPER))
        finally:
            con.close()
        assert "Clopper–Pearson" in text and "bootstrap" not in text
        lines = text.splitlines()
        for (method, pipeline), rates in SUCCESS.items():
            row = next(line for line in lines if line.startswith(f"| {pipeline} | `{method}` |"))
            for rate in rates:
                low, high = clopper_pearson(round(rate * len(PAIRS)), len(PAIRS))
                assert f" {rate:.3f} [{low:.3f}, {high:.3f}] |" in row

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


# base's ACE per pair, beside test_results.ACE: success@2 = [F, T, F, F], @5..25 = [T, T, F, F]
BASE_ACE = {"classical": [INF, INF, INF, INF], "weighted": [2.5, 1.0, INF, INF]}


@pytest.fixture(scope="module")
def paired_study(tmp_path_factory) -> Path:
    """The hand-written study plus `base` (both pipelines, BASE_ACE) and `corner` (not run):
    its database."""
    root = tmp_path_factory.mktemp("paired")
    study = make_study(root)
    rows = Rows()
    for pipeline, aces in BASE_ACE.items():
        rows.registration += [
            _registration("base", pipeline, p, a) for p, a in zip(PAIRS, aces, strict=True)
        ]
    dirs = {**study.dirs, "base": root / "results/base", "corner": root / "results/corner"}
    write_rows(rows, dirs["base"])
    write_rows(Rows(), dirs["corner"], "corner: no checkpoint")
    db = root / "paired.duckdb"
    build_database(db, dirs, study.params, "abc123", VIEWS)
    return db


class TestPairedDifferences:
    def _rows(self, db: Path) -> dict[str, list[str]]:
        text = paired_table(
            records(db, "paired_comparisons.sql"), records(db, "pair_success.sql"),
            [2.0, 5.0, 10.0, 25.0],
        )  # fmt: skip
        lines = text.splitlines()
        assert lines[0] == (
            "| pipeline | method − reference | pairs | Δ ACE < 2 px | Δ ACE < 5 px "
            "| Δ ACE < 10 px | Δ ACE < 25 px |"
        )
        assert lines[-1].endswith(
            "tests in this table's family (Holm's correction runs over them)."
        )
        out = {}
        for line in (ln for ln in lines[2:] if ln.startswith("| ")):
            cells = [c.strip() for c in line.strip("|").split("|")]
            out[f"{cells[0]} {cells[1]}"] = cells[2:]
        return out

    def test_comparisons_in_order(self, paired_study: Path) -> None:
        assert list(self._rows(paired_study)) == [
            "classical `superpoint` − `sift`",  # params order: superpoint, base, transfer
            "classical `base` − `sift`",
            "classical `transfer` − `sift`",
            "weighted `transfer` − `base`",  # Table IV's order
            "weighted `corner` − `base`",
            "weighted `frobenius` − `base`",
            "weighted `transfer_corner` − `base`",
            "weighted `transfer_frobenius` − `base`",
        ]

    def test_differences_and_intervals(self, paired_study: Path) -> None:
        rows = self._rows(paired_study)
        # transfer [T, T, F, F] @2, [T, T, F, F] @5, [T, T, T, F] @10, all @25;
        # sift [T, F, F, F] @2, [T, T, F, F] @5..25
        # exact McNemar: 1 of 1 discordant p = 1, 2 of 2 p = 0.5; Holm over the table: 1
        assert rows["classical `transfer` − `sift`"] == [
            "4",
            "+0.250 [-0.362, +0.699] (1:0) p 1.000, Holm 1.000",
            "+0.000 [-0.490, +0.490] (0:0) p 1.000, Holm 1.000",
            "+0.250 [-0.362, +0.699] (1:0) p 1.000, Holm 1.000",
            "+0.500 [-0.235, +0.850] (2:0) p 0.500, Holm 1.000",
        ]
        # base fails every classical pair: it loses wherever sift succeeds
        assert rows["classical `base` − `sift`"][1:] == [
            "-0.250 [-0.699, +0.362] (0:1) p 1.000, Holm 1.000",
            *["-0.500 [-0.850, +0.235] (0:2) p 0.500, Holm 1.000"] * 3,
        ]
        # weighted: transfer [F, F, F, F] @2, [F, T, F, F] @5..25 against BASE_ACE's
        assert (
            rows["weighted `transfer` − `base`"][1:]
            == ["-0.250 [-0.699, +0.362] (0:1) p 1.000, Holm 1.000"] * 4
        )
        assert rows["classical `base` − `sift`"][0] == "4"

    def test_not_run_and_not_evaluated(self, paired_study: Path) -> None:
        rows = self._rows(paired_study)
        for key in ("classical `superpoint` − `sift`", "weighted `corner` − `base`"):
            assert rows[key] == [NOT_RUN] * 5, key
        for key in ("weighted `frobenius` − `base`", "weighted `transfer_frobenius` − `base`"):
            assert rows[key] == [NOT_EVALUATED] * 5, key

    def test_in_the_report(self, paired_study: Path) -> None:
        con = open_database(paired_study)
        try:
            text = render_report(con, SQL, load_paper(PAPER))
        finally:
            con.close()
        table4 = text[text.index("### Table IV, paired") : text.index("## Paired differences")]
        assert (
            "| weighted | `transfer` − `base` | 4 | -0.250 [-0.699, +0.362] (0:1) p 1.000, "
            "Holm 1.000 |" in table4
        )
        assert "- `corner` not run: corner: no checkpoint" in table4
        section = text[text.index("## Paired differences") : text.index("## Summary")]
        assert "`transfer` − `base`" not in section.split("## Paired differences on the")[0]
        assert "- `superpoint` not run: superpoint: no weights file given" in section
        assert "Tango score interval" in section and "exact conditional McNemar" in section
        cov = interval_coverage(4)
        assert "coverage at 4 pairs" in section and f"minimum {cov.minimum:.3f}" in section

    def test_holm_runs_over_the_table_and_bolds_what_it_rejects(self) -> None:
        """Three comparisons at one threshold: 20:0 (p = 2 * 0.5^20) survives Holm over the
        three cells, 6:0 (p = 0.03125, second smallest: times 2) does not, 0:0 has p = 1."""
        pairs = [f"p{i:02d}" for i in range(40)]

        def rows(method: str, wins: int) -> list[dict]:
            return [
                {"test_set": "test", "method": method, "pipeline": "weighted", "eps": 10.0,
                 "pair": k, "success": i < wins}
                for i, k in enumerate(pairs)
            ]  # fmt: skip

        comparisons = [
            {"family": "table4", "pipeline": "weighted", "method": m, "reference": "ref",
             "evaluated": True, "method_not_run": None, "reference_not_run": None}
            for m in ("strong", "weak", "null")
        ]  # fmt: skip
        outcomes = rows("strong", 20) + rows("weak", 6) + rows("null", 0) + rows("ref", 0)
        text = paired_table(comparisons, outcomes, [10.0])
        assert "| **+0.500 [" in text and "(20:0) p <0.001, Holm <0.001** |" in text
        assert "| +0.150 [" in text and "(6:0) p 0.031, Holm 0.062 |" in text
        assert "(0:0) p 1.000, Holm 1.000 |" in text
        assert "3 tests in this table's family" in text

    def test_different_pairs_are_an_error(self, paired_study: Path) -> None:
        pair_rows = [
            r for r in records(paired_study, "pair_success.sql")
            if not (r["method"] == "sift" and r["pair"] == PAIRS[0])
        ]  # fmt: skip
        with pytest.raises(
            ResultsError, match=r"base - sift \(classical\): .*different test pairs"
        ):
            paired_table(records(paired_study, "paired_comparisons.sql"), pair_rows, [2.0])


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

    @pytest.mark.parametrize(
        "sql",
        [
            "COPY (SELECT 42) TO '{tmp}/x.csv'",
            "SELECT * FROM read_csv('/etc/passwd', sep=':', header=false)",
            "SELECT * FROM read_text('/etc/passwd')",
            "SELECT * FROM glob('/etc/*')",
            "ATTACH '{tmp}/other.duckdb'",
            "INSTALL httpfs",
            "LOAD httpfs",
            "SET enable_external_access = true",
        ],
    )
    def test_query_reaches_nothing_but_the_database(
        self, study: Study, tmp_path: Path, monkeypatch, capsys, sql: str
    ) -> None:
        monkeypatch.setenv("HOME", str(tmp_path))  # where INSTALL would put ~/.duckdb
        code = main(["query", sql.format(tmp=tmp_path), "--db", str(study.db)])
        err = capsys.readouterr().err
        assert code == 2 and err.startswith("error: query failed:"), err
        assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written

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
