"""`xspec export`: the MultiPoint network as ONNX, dynamic batch/height/width, same numbers."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import torch

from xspec.cli import main
from xspec.model.export import MIN_OPSET, opset_range, written_opset
from xspec.model.io import load_model, save_weights
from xspec.model.network import MultiPoint, logits_to_heatmap

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")


def _trained_looking(model: MultiPoint) -> MultiPoint:
    """Non-trivial BatchNorm statistics, so eval-mode BN is not the identity."""
    generator = torch.Generator().manual_seed(1)
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            n = module.num_features
            module.running_mean.copy_(torch.randn(n, generator=generator) * 0.1)
            module.running_var.copy_(torch.rand(n, generator=generator) + 0.5)
    return model


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, Path]:
    """A small checkpoint and its ONNX export through the command line (exported once)."""
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("export")
    checkpoint, onnx_path = root / "tiny.pt", root / "tiny.onnx"
    save_weights(checkpoint, _trained_looking(MultiPoint(width=0.125, descriptor_dim=16)))
    assert main(["export", str(checkpoint), "--onnx", str(onnx_path)]) == 0
    return checkpoint, onnx_path


def test_outputs_are_named_with_dynamic_axes(exported) -> None:
    _, path = exported
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["image"]
    assert [o.name for o in session.get_outputs()] == ["logits", "heatmap", "descriptors"]
    assert all(isinstance(d, str) for d in np.array(session.get_inputs()[0].shape)[[0, 2, 3]])


@pytest.mark.parametrize("shape", [(1, 1, 64, 96), (2, 1, 120, 160)])
def test_onnxruntime_matches_pytorch(exported, shape: tuple[int, int, int, int]) -> None:
    checkpoint, path = exported
    model = load_model(checkpoint).eval()
    image = torch.rand(*shape, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        out = model(image)
    heatmap = logits_to_heatmap(out["logits"])
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    logits, onnx_heatmap, descriptors = session.run(None, {"image": image.numpy()})
    b, _, h, w = shape
    assert logits.shape == (b, 65, h // 8, w // 8) and onnx_heatmap.shape == (b, h, w)
    assert descriptors.shape == (b, 16, h // 8, w // 8)
    np.testing.assert_allclose(onnx_heatmap, heatmap.numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(descriptors, out["descriptors"].numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(logits, out["logits"].numpy(), atol=1e-4, rtol=0)


def test_missing_checkpoint_is_a_user_error(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "missing.pt"
    assert main(["export", str(missing), "--onnx", str(tmp_path / "m.onnx")]) == 2
    assert str(missing) in capsys.readouterr().err


@pytest.mark.parametrize(
    ("where", "message"),
    [
        ("{tmp}", "is a folder"),
        ("{tmp}/no/such/dir/m.onnx", "the folder {tmp}/no/such/dir does not exist"),
        ("/proc/xspec_m.onnx", "cannot write /proc/xspec_m.onnx"),
    ],
)
def test_bad_onnx_path_is_one_error_and_creates_nothing(
    exported, tmp_path: Path, capsys, where: str, message: str
) -> None:
    checkpoint, _ = exported
    before = sorted(tmp_path.rglob("*"))
    target = where.format(tmp=tmp_path)
    assert main(["export", str(checkpoint), "--onnx", target]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message.format(tmp=tmp_path) in err, err
    assert sorted(tmp_path.rglob("*")) == before  # no folder made


def _export(capsys, checkpoint: Path, onnx_path: Path, *args: str) -> tuple[int, str]:
    code = main(["export", str(checkpoint), "--onnx", str(onnx_path), *args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("opset", ["1", "17", "newest+1", "99999", "-5"])
def test_opset_out_of_range_is_refused_before_any_work(
    exported, tmp_path: Path, capsys, monkeypatch, opset: str
) -> None:
    """It used to print the converter's traceback, write opset 18 and exit 0."""
    low, high = opset_range()
    opset = str(high + 1) if opset == "newest+1" else opset

    def no_export(*args: object, **kwargs: object) -> None:
        raise AssertionError("exported")

    monkeypatch.setattr(torch.onnx, "export", no_export)
    code, err = _export(capsys, exported[0], tmp_path / "m.onnx", "--opset", opset)
    assert (code, err) == (2, f"error: --opset {opset}: the installed exporter writes opsets "
                              f"{low} to {high}\n")  # fmt: skip
    assert not any(tmp_path.iterdir())


def test_the_opset_asked_is_the_one_written(exported, tmp_path: Path, capsys) -> None:
    path = tmp_path / "m.onnx"
    code, err = _export(capsys, exported[0], path, "--opset", "20")
    assert code == 0, err
    assert written_opset(path) == 20
    low, high = opset_range()
    assert low <= written_opset(exported[1]) <= high  # torch's default (20 in torch 2.13)
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert f"from {MIN_OPSET}" in capsys.readouterr().out


def test_a_model_of_another_opset_is_not_kept(exported, tmp_path: Path, capsys, monkeypatch):
    """Below 18 torch's conversion fails and it keeps 18 (refused beforehand since MIN_OPSET is
    18; let 17 through to see the written model checked)."""
    monkeypatch.setattr("xspec.model.export.MIN_OPSET", 17)
    path = tmp_path / "m.onnx"
    path.write_bytes(b"earlier")
    code, err = _export(capsys, exported[0], path, "--opset", "17")
    assert code == 2
    assert err.splitlines()[-1] == "error: opset 17 was asked but the exporter wrote opset 18"
    assert path.read_bytes() == b"earlier" and [p.name for p in tmp_path.iterdir()] == ["m.onnx"]


def test_full_disk_leaves_nothing_and_the_earlier_model(exported, full_disk: Path, capsys):
    """A real 64 KiB tmpfs (the model takes about 100 KB): it used to leave a truncated .onnx."""
    path = full_disk / "m.onnx"
    path.write_bytes(b"earlier")
    code, err = _export(capsys, exported[0], path)
    assert (code, err) == (2, f"error: cannot write {path}: No space left on device\n")
    assert path.read_bytes() == b"earlier" and [p.name for p in full_disk.iterdir()] == ["m.onnx"]


@pytest.fixture
def external_data(monkeypatch) -> None:
    """The exporter's external-data layout (``<name>.data`` beside the model), which it picks
    by itself only for models over 2 GB."""
    save = functools.partialmethod(torch.onnx.ONNXProgram.save, external_data=True)
    monkeypatch.setattr(torch.onnx.ONNXProgram, "save", save)


def test_external_data_is_written_beside_and_removed_when_unused(
    exported, tmp_path: Path, capsys, monkeypatch, external_data
) -> None:
    path, data = tmp_path / "m.onnx", tmp_path / "m.onnx.data"
    code, err = _export(capsys, exported[0], path)
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx", "m.onnx.data"]
    ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])  # finds its data
    monkeypatch.undo()  # the next export keeps its weights inside the model
    assert _export(capsys, exported[0], path)[0] == 0
    assert not data.exists() and [p.name for p in tmp_path.iterdir()] == ["m.onnx"]


def test_full_disk_with_external_data(exported, full_disk: Path, capsys, external_data) -> None:
    path, data = full_disk / "m.onnx", full_disk / "m.onnx.data"
    path.write_bytes(b"earlier")
    data.write_bytes(b"earlier data")
    code, err = _export(capsys, exported[0], path)
    assert (code, err) == (2, f"error: cannot write {path}: No space left on device\n")
    assert path.read_bytes() == b"earlier" and data.read_bytes() == b"earlier data"
    assert sorted(p.name for p in full_disk.iterdir()) == ["m.onnx", "m.onnx.data"]
