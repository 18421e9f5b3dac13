"""`xspec export`: the MultiPoint network as ONNX, dynamic batch/height/width, same numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from xspec.cli import main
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
        ("/proc/xspec_m.onnx", "cannot write the ONNX file"),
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
