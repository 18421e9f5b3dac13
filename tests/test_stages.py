"""Stage entry points: bad input fails before any work and names the culprit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from .conftest import ROOT, tiny_params


def _stage(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / f"stages/{name}.py"), *args],
        cwd=cwd, capture_output=True, text=True, check=False,
    )  # fmt: skip


def test_synthesize_with_real_source_writes_only_a_note(tmp_path: Path) -> None:
    raw = tiny_params(data={"source": "multipoint", "train_images": "/x/t.hdf5"})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    out = _stage("synthesize", "--out", "data/synthetic", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert [p.name for p in (tmp_path / "data/synthetic").iterdir()] == ["NOT_GENERATED.txt"]


def test_bad_params_fail_before_any_output(tmp_path: Path) -> None:
    raw = tiny_params(split={"val_fraction": 2.0})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    for name, args in (
        ("synthesize", ["--out", "data/synthetic"]),
        ("split", ["--out", "data/split.json", "--figure", "f.png"]),
    ):
        out = _stage(name, *args, cwd=tmp_path)
        assert out.returncode == 2
        assert out.stderr.strip() == (
            "error: params.yaml: split.val_fraction = 2.0: Input should be less than 1"
        )
    assert not (tmp_path / "data").exists()


def test_split_names_a_missing_real_file(tmp_path: Path) -> None:
    data = {
        "source": "multipoint",
        "train_images": str(tmp_path / "nowhere/training.hdf5"),
        "train_labels": str(tmp_path / "labels.hdf5"),
        "test_images": str(tmp_path / "test.hdf5"),
        "test_labels": None,
    }
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(tiny_params(data=data)))
    out = _stage("split", "--out", "split.json", "--figure", "f.png", cwd=tmp_path)
    assert out.returncode == 2
    assert "nowhere/training.hdf5: file not found" in out.stderr
    assert not (tmp_path / "split.json").exists()


def test_pretrain_unknown_variant(tmp_path: Path) -> None:
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(tiny_params()))
    out = _stage(
        "pretrain", "--variant", "superpoint", "--split", "s.json", "--checkpoint", "c",
        "--out", "o", "--live", "l", cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2 and "pretrain.variants has no 'superpoint'" in out.stderr
