"""Export the MultiPoint feature network to ONNX, with dynamic batch, height and width.

The ONNX model takes ``image`` (B, 1, H, W) float32 in [0, 1], H and W multiples of 8 and at least
16, and returns what :meth:`MultiPoint.forward` returns plus the heatmap:

- ``logits``: (B, 65, H/8, W/8) detector logits (64 pixel positions of each 8x8 cell, dustbin);
- ``heatmap``: (B, H, W) keypoint probabilities (softmax over the 65, dustbin dropped, pixel
  shuffle), as :func:`xspec.model.network.logits_to_heatmap`;
- ``descriptors``: (B, D, H/8, W/8) unit-length dense descriptors.

It uses torch's ``torch.export``-based ONNX exporter, which needs the ``onnx`` and ``onnxscript``
packages (``pip install -e '.[export]'``); :func:`check_onnx` compares the exported model with
PyTorch using ``onnxruntime``.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from xspec.errors import UserError, check_output_file
from xspec.model.io import load_model
from xspec.model.network import CELL, MultiPoint, logits_to_heatmap

INPUT_NAME = "image"
OUTPUT_NAMES = ("logits", "heatmap", "descriptors")
MIN_CELLS = 2  # reflection padding at the 1/8 level needs at least 2 cells per side


class ExportedFeatures(nn.Module):
    """MultiPoint with tuple outputs for ONNX: (B, 1, H, W) -> (logits (B, 65, H/8, W/8),
    heatmap (B, H, W), descriptors (B, D, H/8, W/8))."""

    def __init__(self, model: MultiPoint) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        out = self.model(image)
        return out["logits"], logits_to_heatmap(out["logits"]), out["descriptors"]


def _require(*modules: str) -> None:
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise UserError(
            f"ONNX export needs the packages {', '.join(missing)}: pip install -e '.[export]'"
        )


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Hide the exporter's noise that says nothing about this model (torchvision ops it skips,
    pytree deprecations)."""
    logger = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*LeafSpec.*", category=FutureWarning)
            yield
    finally:
        logger.setLevel(level)


def export_model(model: MultiPoint, path: str | Path, opset: int | None = None) -> Path:
    """Write ``model`` (put in eval mode) to the ONNX file ``path``; returns the path."""
    _require("onnx", "onnxscript")
    path = check_output_file(path, "onnx file")
    wrapper = ExportedFeatures(model.eval()).eval()
    dim = torch.export.Dim
    hc, wc = dim("hc", min=MIN_CELLS), dim("wc", min=MIN_CELLS)
    shapes = {"image": {0: dim("batch", min=1), 2: CELL * hc, 3: CELL * wc}}
    example = torch.rand(2, 1, 8 * CELL, 12 * CELL)
    kwargs = {} if opset is None else {"opset_version": opset}
    with torch.no_grad(), _quiet_exporter():
        program = torch.onnx.export(
            wrapper, (example,), dynamo=True, dynamic_shapes=shapes, input_names=[INPUT_NAME],
            output_names=list(OUTPUT_NAMES), verbose=False, **kwargs,
        )  # fmt: skip
    if program is None:
        raise RuntimeError("torch.onnx.export returned no program")
    try:
        program.save(str(path))
    except OSError as err:
        raise UserError(f"{path}: cannot write the ONNX file: {err}") from err
    model.eval()
    return path


def export_onnx(checkpoint: str | Path, path: str | Path, opset: int | None = None) -> Path:
    """Load a checkpoint written by :mod:`xspec.model.io` and export its network to ``path``.

    Raises:
        CheckpointError (a UserError): the checkpoint is missing or not a MultiPoint checkpoint.
        UserError: onnx or onnxscript is not installed.
    """
    return export_model(load_model(checkpoint), path, opset)


def check_onnx(
    model: MultiPoint, path: str | Path, sizes: Sequence[tuple[int, int, int]] = ((1, 64, 96),)
) -> dict[str, float]:
    """Largest absolute difference per output between onnxruntime and PyTorch (eval mode, fp32)
    on seeded random images of each (B, H, W) in ``sizes``."""
    _require("onnxruntime")
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    wrapper = ExportedFeatures(model.eval()).eval()
    generator = torch.Generator().manual_seed(0)
    diff = dict.fromkeys(OUTPUT_NAMES, 0.0)
    for b, h, w in sizes:
        image = torch.rand(b, 1, h, w, generator=generator)
        with torch.no_grad():
            expected = wrapper(image)
        got = session.run(list(OUTPUT_NAMES), {INPUT_NAME: image.numpy()})
        for name, e, g in zip(OUTPUT_NAMES, expected, got, strict=True):
            if tuple(e.shape) != g.shape:
                raise AssertionError(f"{name}: ONNX shape {g.shape}, torch {tuple(e.shape)}")
            diff[name] = max(diff[name], float(np.abs(e.numpy() - g).max()))
    return diff
