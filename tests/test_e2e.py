"""End to end: the real DVC graph on tiny params, in a temporary copy of the project."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from xspec.data.hdf5 import check_image_file, read_attrs
from xspec.data.split import read_split
from xspec.model.io import load_model

from .conftest import ROOT

pytestmark = pytest.mark.e2e


def _run(cmd: list[str], cwd: Path) -> str:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    assert out.returncode == 0, f"{' '.join(cmd)} failed:\n{out.stdout}\n{out.stderr}"
    return out.stdout + out.stderr


def _query_json(project: Path, db: Path, sql: str) -> list[dict]:
    """`xspec query --format json` on ``db``, from the project folder."""
    return json.loads(_run(["xspec", "query", sql, "--db", str(db), "--format", "json"], project))


def _copy_project(dest: Path) -> Path:
    """The project as a fresh clone has it (tracked and not ignored files), in a new git repo."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    generated = ("data/", "models/", "results/")  # DVC outputs of a local run, not in a clone
    for rel in files:
        if (ROOT / rel).is_file() and not rel.startswith(generated):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)
    shutil.copy2(ROOT / "tests/params.tiny.yaml", dest / "params.yaml")
    for path in (dest / "reports").glob("**/*.png"):
        path.unlink()  # the committed default-run figures must be regenerated, not reused
    _run(["git", "init", "-q"], dest)
    _run(["git", "add", "-A"], dest)  # a clone has history; dvclive reads the HEAD revision
    _run(
        ["git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", "commit", "-qm", "copy"],
        dest,
    )
    return dest


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    proj = _copy_project(tmp_path_factory.mktemp("xspec"))
    _run(["dvc", "repro"], proj)
    return proj


def test_repro_writes_the_data_and_split(project: Path) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    split = read_split(project / "data/split.json")
    n_train = sum(f["pairs"] for f in params["synthesize"]["flights"] if f["split"] == "train")
    n_test = sum(f["pairs"] for f in params["synthesize"]["flights"] if f["split"] == "test")
    assert len(split.train.keys) + len(split.val.keys) == n_train
    assert len(split.test.keys) == n_test
    assert not set(split.train.keys) & set(split.val.keys)
    assert list(check_image_file(project / split.test.images, read_values=True)) == split.test.keys
    test_flights = {a["flight"] for a in read_attrs(project / split.test.images).values()}
    train_flights = {a["flight"] for a in read_attrs(project / split.train.images).values()}
    assert test_flights and train_flights and not test_flights & train_flights
    assert (project / "reports/figures/dataset_examples.png").stat().st_size > 10_000


@pytest.mark.parametrize("variant", ["multipoint", "multipoint_w"])
def test_repro_pretrains_both_networks(project: Path, variant: str) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    model = load_model(project / f"models/pretrain/{variant}.pt")
    assert model.config["width"] == params["model"]["width"]
    metrics = json.loads((project / f"dvclive/pretrain/{variant}/metrics.json").read_text())
    assert metrics["epoch"] == params["pretrain"]["train"]["epochs"]
    assert {"total", "detector", "descriptor", "label_recall"} <= set(metrics["val"])
    ckpt = torch.load(project / f"models/pretrain/{variant}.ckpt", weights_only=True)
    assert ckpt["state"]["finished"]


def _changed_stages(project: Path, edit) -> set[str]:
    """The stages `dvc status` lists after an edit of params.yaml (the edit is undone). DVC
    lists the stages whose own params or deps changed; stages downstream rerun when those
    stages' outputs change."""
    text = (project / "params.yaml").read_text()
    raw = yaml.safe_load(text)
    edit(raw)
    (project / "params.yaml").write_text(yaml.safe_dump(raw))
    try:
        return set(json.loads(_run(["dvc", "status", "--json"], project)))
    finally:
        (project / "params.yaml").write_text(text)


def test_repro_is_up_to_date_and_params_rerun_only_dependents(project: Path) -> None:
    assert "up to date" in _run(["dvc", "status"], project)

    def split_seed(p):
        p["split"]["seed"] = 2

    def transfer_weight(p):
        p["finetune"]["variants"]["transfer"]["loss"]["transfer"] = 0.5

    def weighted_pretrain(p):
        p["pretrain"]["variants"]["multipoint_w"]["detector"] = 0.5

    def correct_px(p):
        p["evaluate"]["thresholds"]["correct_px"] = 2.0

    def sift_option(p):
        p["evaluate"]["methods"]["sift"]["options"] = {"nfeatures": 100}

    def second_seed(p):
        p["second_test"]["seed"] = 9

    assert _changed_stages(project, split_seed) == {"split"}
    assert _changed_stages(project, transfer_weight) == {"finetune@transfer"}
    assert _changed_stages(project, weighted_pretrain) == {"pretrain@multipoint_w"}
    # A metric threshold rescores the predictions; no network, no predict stage reruns.
    assert _changed_stages(project, correct_px) == {"score", "second_test_score", "report"}
    # sift's settings file changes (predict@sift reruns when it does); sift is in
    # second_test.methods too
    assert _changed_stages(project, sift_option) == {
        "predict_settings", "score", "second_test", "report"
    }  # fmt: skip
    assert _changed_stages(project, second_seed) == {"second_test", "report"}


def test_a_weighted_pipeline_change_reruns_only_the_methods_on_it(project: Path) -> None:
    """After predict_settings has rewritten the methods' settings files for a new
    evaluate.weighted, the predict stages whose file changed are the methods on the weighted
    pipeline; the classical-only ones (baselines and a learned threshold variant) stay."""
    params = project / "params.yaml"
    text = params.read_text()
    raw = yaml.safe_load(text)
    raw["evaluate"]["weighted"]["temperature"] = 0.02
    params.write_text(yaml.safe_dump(raw))
    try:
        _run(["dvc", "repro", "predict_settings"], project)
        changed = set(json.loads(_run(["dvc", "status", "--json"], project)))
    finally:
        params.write_text(text)
        _run(["dvc", "repro", "predict_settings"], project)
    weighted = {n for n, m in raw["evaluate"]["methods"].items() if "weighted" in m["pipelines"]}
    assert weighted and "multipoint_t5e_3" not in weighted
    # second_test and report read evaluate.weighted themselves (one stage each)
    assert changed == {f"predict@{n}" for n in weighted} | {"second_test", "report"}
    assert "up to date" in _run(["dvc", "status"], project)


def test_repro_finetunes_every_variant(project: Path) -> None:
    variants = yaml.safe_load((project / "params.yaml").read_text())["finetune"]["variants"]
    shown = json.loads(_run(["dvc", "metrics", "show", "--json"], project))
    metrics = next(iter(shown.values()))["data"]
    for variant in variants:
        best = metrics[f"metrics/finetune/{variant}.json"]["data"]["best"]
        assert 0.0 <= best["val/success"] <= 1.0 and best["epoch"] >= 0
        assert load_model(project / f"models/finetune/{variant}.pt").config


def test_real_data_source_generates_nothing(project: Path, write_dataset, tmp_path: Path) -> None:
    """data.source: multipoint reads the user's files; the synthetic images are not rendered.
    (Training images at least the tiny params' crop, 128 x 160, which `split` now checks.)"""
    train = write_dataset("training", 6, shape=(128, 160))
    test = write_dataset("test", 2, seed=4)
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["data"] = {
        "source": "multipoint",
        "train_images": str(train[0]),
        "train_labels": str(train[1]),
        "test_images": str(test[0]),
        "test_labels": str(test[1]),
    }
    real = _copy_project(tmp_path / "real")
    (real / "params.yaml").write_text(yaml.safe_dump(params))
    _run(["dvc", "repro", "split"], real)
    assert not list((real / "data").glob("**/*.hdf5"))  # split no longer needs synthesize
    split = read_split(real / "data/split.json")
    assert split.source == "multipoint" and split.train.images == str(train[0])
    assert len(split.train.keys) + len(split.val.keys) == 6 and len(split.test.keys) == 2


def test_repro_predicts_and_scores_every_method(project: Path) -> None:
    from xspec.evaluation.predict import read_header, read_predictions

    evaluate = yaml.safe_load((project / "params.yaml").read_text())["evaluate"]
    n_test = len(read_split(project / "data/split.json").test.keys)
    for name, spec in evaluate["methods"].items():
        predictions = project / f"results/predict/{name}/predictions.h5"
        status = json.loads((project / f"results/score/{name}/method.json").read_text())
        rows = (project / f"results/score/{name}/registration.csv").read_text().splitlines()
        if spec["kind"] == "superpoint" and not spec.get("options", {}).get("weights"):
            assert "no weights file" in read_header(predictions).not_run
            assert "no weights file" in status["not_run"] and len(rows) == 1  # the header
            continue
        assert status == {"not_run": None}
        pairs = list(read_predictions(predictions))
        assert len(pairs) == n_test and set(pairs[0].estimates) == set(spec["pipelines"])
        assert len(rows) == 1 + n_test * len(spec["pipelines"])


def test_repro_reports_results_in_duckdb(project: Path) -> None:
    """The report stage: every evaluate row in the database, `xspec query` on it, the tables,
    the headline metrics and the figures."""
    import duckdb

    evaluate = yaml.safe_load((project / "params.yaml").read_text())["evaluate"]
    n_test = len(read_split(project / "data/split.json").test.keys)
    con = duckdb.connect(str(project / "reports/results.duckdb"), read_only=True)
    try:
        assert con.execute("SELECT count(*) FROM runs").fetchone()[0] == 1
        for name, spec in evaluate["methods"].items():
            rows = con.execute(
                "SELECT count(*) FROM registration WHERE method = ?", [name]
            ).fetchone()[0]
            not_run = con.execute("SELECT not_run FROM methods WHERE method = ?", [name]).fetchone()
            if spec["kind"] == "superpoint" and not spec.get("options", {}).get("weights"):
                assert rows == 0 and "no weights file" in not_run[0]
            else:
                assert rows == n_test * len(spec["pipelines"]) and not_run == (None,)
        assert con.execute("SELECT count(*) FROM matches").fetchone()[0] > 0
    finally:
        con.close()
    out = _run(
        ["xspec", "query", "SELECT method, count(*) AS n FROM registration GROUP BY ALL",
         "--format", "json"],
        project,
    )  # fmt: skip
    assert {r["method"] for r in json.loads(out)} == {
        m for m, s in evaluate["methods"].items() if s["kind"] != "superpoint"
    }
    tables = (project / "reports/tables.md").read_text()
    assert "## Table I" in tables and "## Table IV" in tables and "not run" in tables
    metrics = json.loads((project / "metrics/report.json").read_text())
    assert "superpoint" not in metrics
    assert 0.0 <= metrics["sift"]["classical"]["success@10"] <= 1.0
    for name in ("ace_boxplot", "success_curves", "alignment_overlays", "matches"):
        assert (project / f"reports/figures/{name}.png").stat().st_size > 5_000


def test_repro_renders_predicts_and_reports_the_second_test_set(project: Path) -> None:
    """The second_test and second_test_score stages: the held-out set rendered with its own
    seed and flights, every method of second_test.methods predicted and scored on it, its rows
    in the database and its table in the report."""
    params = yaml.safe_load((project / "params.yaml").read_text())
    second, methods = params["second_test"], params["evaluate"]["methods"]
    images = project / "data/second_test/test.hdf5"
    keys = list(check_image_file(images, read_values=True))
    assert len(keys) == sum(f["pairs"] for f in second["flights"])
    assert {a["flight"] for a in read_attrs(images).values()} == {
        f["name"] for f in second["flights"]
    }
    for name in second["methods"]:
        status = json.loads((project / f"results/second_test/score/{name}/method.json").read_text())
        assert (status["not_run"] is None) == (methods[name]["kind"] != "superpoint")
        assert (project / f"results/second_test/predict/{name}/predictions.h5").is_file()
    db = project / "reports/results.duckdb"
    rows = _query_json(
        project, db,
        "SELECT method, count(*) AS n FROM second_test_registration GROUP BY ALL ORDER BY ALL",
    )  # fmt: skip
    assert rows == [
        {"method": m, "n": len(keys) * len(methods[m]["pipelines"])}
        for m in sorted(second["methods"])
        if methods[m]["kind"] != "superpoint"
    ]
    tables = (project / "reports/tables.md").read_text()
    assert "## Second test set (held out, used for no choice)" in tables
    assert f"| classical | `sift` | second (held out) | {len(keys)} | " in tables


def test_sweep_experiments_collected_into_duckdb(project: Path, tmp_path: Path) -> None:
    """`xspec experiments sweep` queues an experiment on one loss weight (`dvc exp run -S` on
    that key) and runs it in DVC's temporary copy of the project: only that variant's
    fine-tuning and what reads it rerun, no other variant. `xspec experiments collect` puts
    its per-pair rows, read from its commit, beside the workspace's, with their params, and the
    success rates equal each one's own metrics/report.json. (One value, not a grid, to keep CI
    short: DVC expands grids itself, and ``sweep_commands`` is tested on one.)"""
    key = "finetune.variants.transfer.loss.transfer"
    _run(["git", "add", "-A"], project)  # experiments are queued on a commit of the study
    _run(["git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", "commit", "-qm", "repro"],
         project)  # fmt: skip
    out = _run(
        ["xspec", "experiments", "sweep", "transfer", "transfer=0.5", "--name", "lt", "--run"],
        project,
    )
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert "finetune@transfer" in ran, out
    assert ran <= {"finetune@transfer", "predict@transfer", "score", "report"}
    db = tmp_path / "experiments.duckdb"
    out = _run(["xspec", "experiments", "collect", "--out", str(db)], project)
    assert "2 of 2 experiments loaded" in out
    rows = _query_json(
        project, db,
        f'SELECT experiment, rev, loaded, "{key}" AS weight FROM experiments ORDER BY weight',
    )  # fmt: skip
    assert [(r["loaded"], r["weight"]) for r in rows] == [(True, 0.5), (True, 1.0)]
    swept = rows[0]["experiment"]
    assert swept.startswith("lt") and rows[1]["experiment"] == "workspace"
    success = _query_json(
        project, db,
        "SELECT experiment, method, pipeline, eps, success FROM method_success "
        "WHERE not_run IS NULL",
    )  # fmt: skip
    revs = {r["experiment"]: r["rev"] for r in rows}
    for name, rev in revs.items():
        if name == "workspace":
            metrics = json.loads((project / "metrics/report.json").read_text())
        else:
            metrics = json.loads(_run(["git", "show", f"{rev}:metrics/report.json"], project))
        ours = {
            (r["method"], r["pipeline"], f"success@{r['eps']:g}"): r["success"]
            for r in success
            if r["experiment"] == name
        }
        theirs = {
            (m, p, k): v for m, ps in metrics.items() for p, ks in ps.items() for k, v in ks.items()
        }
        assert ours == pytest.approx(theirs) and ours
    sweep = json.loads(
        _run(["xspec", "experiments", "success", "--db", str(db), "--format", "json"], project)
    )
    weights = {r["experiment"]: r["lambda_t"] for r in sweep if r["method"] == "transfer"}
    assert weights == {swept: 0.5, "workspace": 1.0}
    assert all(r["low"] <= r["success"] <= r["high"] for r in sweep)
    _run(["xspec", "query", "--file", "reports/sql/sweep_pairs.sql", "--db", str(db)], project)


def test_exp_run_threshold_rescores_without_networks(project: Path) -> None:
    """`dvc exp run -S evaluate.thresholds.correct_px=2` reruns scoring and the report only, and
    the stricter threshold counts no more correct matches."""
    import duckdb

    def correct() -> int:
        con = duckdb.connect(str(project / "reports/results.duckdb"), read_only=True)
        try:
            return con.execute("SELECT count_if(correct) FROM matches").fetchone()[0]
        finally:
            con.close()

    before = correct()
    out = _run(["dvc", "exp", "run", "-S", "evaluate.thresholds.correct_px=2"], project)
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == {"score", "second_test_score", "report"}
    assert correct() <= before


def test_changed_data_seed_retrains_every_network(project: Path, tmp_path: Path) -> None:
    """`synthesize.seed` changed in a finished study: `dvc repro` re-renders the data and
    retrains every network from scratch (no finished checkpoint is taken up, although the
    persisted checkpoints of the old run are still there), so every network changes."""
    study = tmp_path / "study"
    shutil.copytree(project, study, symlinks=True)
    trained = sorted((study / "models").glob("*/*.pt"))
    assert trained and all(p.with_suffix(".ckpt").is_file() for p in trained)
    before = {p: p.read_bytes() for p in trained}
    raw = yaml.safe_load((study / "params.yaml").read_text())
    raw["synthesize"]["seed"] += 4
    (study / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    out = _run(["dvc", "repro", "finetune"], study)
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert {f"pretrain@{v}" for v in raw["pretrain"]["variants"]} <= ran, out
    assert {f"finetune@{v}" for v in raw["finetune"]["variants"]} <= ran, out
    assert "resuming" not in out, out
    assert out.count("starting afresh") == len(trained), out
    assert [p for p in trained if p.read_bytes() == before[p]] == [], "unchanged networks"
