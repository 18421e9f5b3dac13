"""Each method's settings file (xspec.evaluation.settings, the predict_settings stage): what it
holds, that a pipeline's change touches only the methods on that pipeline, and the predict
stage's check of it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from xspec.errors import UserError
from xspec.evaluation.settings import (
    check_settings,
    method_settings,
    settings_text,
    write_settings,
)
from xspec.params import validate_params

from .conftest import tiny_params
from .test_stages import _stage


def _evaluate(**weighted):
    raw = tiny_params()
    raw["evaluate"]["weighted"] = {**raw["evaluate"]["weighted"], **weighted}
    return validate_params(raw).evaluate


def test_a_method_holds_the_protocol_its_entry_and_its_pipelines_only() -> None:
    evaluate = _evaluate()
    sift, transfer = method_settings("sift", evaluate), method_settings("transfer", evaluate)
    assert list(sift["pipelines"]) == ["classical"]
    assert list(transfer["pipelines"]) == ["classical", "weighted"]
    assert transfer["pipelines"]["weighted"]["ransac"]["threshold"] == 6.0
    assert sift["pipelines"]["classical"] == evaluate.classical.model_dump(mode="json")
    assert sift["method"] == {"name": "sift", **evaluate.methods["sift"].model_dump(mode="json")}
    assert sift["protocol"] == transfer["protocol"]
    assert sift["protocol"]["homography"]["rotation"] == evaluate.homography.rotation
    assert sift["protocol"]["seed"] == evaluate.seed and "thresholds" not in sift["protocol"]


def test_a_weighted_change_rewrites_the_weighted_methods_files_only(tmp_path: Path) -> None:
    before = {p.stem: p.read_bytes() for p in write_settings(_evaluate(), tmp_path / "a")}
    after = {
        p.stem: p.read_bytes() for p in write_settings(_evaluate(temperature=0.02), tmp_path / "b")
    }
    assert set(before) == set(after) == set(_evaluate().methods)
    changed = {name for name in before if before[name] != after[name]}
    weighted = {n for n, m in _evaluate().methods.items() if "weighted" in m.pipelines}
    assert changed == weighted and "sift" not in changed and "transfer" in changed
    assert json.loads(after["transfer"])["pipelines"]["weighted"]["temperature"] == 0.02


def test_check_names_the_file_and_the_method(tmp_path: Path) -> None:
    evaluate = _evaluate()
    path = tmp_path / "transfer.json"
    path.write_text(settings_text("transfer", evaluate))
    check_settings(path, "transfer", evaluate, "params.yaml")
    with pytest.raises(UserError, match=r"transfer\.json does not hold params\.yaml's settings"):
        check_settings(path, "transfer", _evaluate(temperature=0.02), "params.yaml")
    with pytest.raises(UserError, match=r"sift\.json: no such settings file for method 'sift'"):
        check_settings(tmp_path / "sift.json", "sift", evaluate, "params.yaml")


def test_predict_stage_refuses_a_stale_settings_file_before_any_work(tmp_path: Path) -> None:
    raw = tiny_params()
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    out = _stage("predict_settings", "--out", "settings", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert sorted(p.stem for p in (tmp_path / "settings").iterdir()) == sorted(
        raw["evaluate"]["methods"]
    )
    raw["evaluate"]["classical"]["threshold"] = 2.0
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    out = _stage(
        "predict", "--method", "sift", "--split", "nowhere.json", "--out", "results/sift",
        "--settings", "settings/sift.json", cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2
    assert "settings/sift.json does not hold params.yaml's settings of method 'sift'" in out.stderr
    assert not (tmp_path / "results").exists()
