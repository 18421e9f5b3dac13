"""Export the MultiPoint feature network to ONNX, with dynamic batch, height and width.

The ONNX model takes ``image`` (B, 1, H, W) float32 in [0, 1], H and W multiples of 8 and at least
16, and returns what :meth:`MultiPoint.forward` returns plus the heatmap:

- ``logits``: (B, 65, H/8, W/8) detector logits (64 pixel positions of each 8x8 cell, dustbin);
- ``heatmap``: (B, H, W) keypoint probabilities (softmax over the 65, dustbin dropped, pixel
  shuffle), as :func:`xspec.model.network.logits_to_heatmap`;
- ``descriptors``: (B, D, H/8, W/8) unit-length dense descriptors.

It uses torch's ``torch.export``-based ONNX exporter, which needs the ``onnx`` and ``onnxscript``
packages (``pip install -e '.[export]'``); :func:`check_onnx` compares the exported model with
PyTorch using ``onnxruntime``. The opset is one of :func:`opset_range` (checked before any work,
and in the written model), and the file is written whole or not at all (:func:`save_program`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from xspec.atomic import write_error
from xspec.errors import UserError, check_output_file
from xspec.model.io import load_model
from xspec.model.network import CELL, MultiPoint, logits_to_heatmap

INPUT_NAME = "image"
OUTPUT_NAMES = ("logits", "heatmap", "descriptors")
MIN_CELLS = 2  # reflection padding at the 1/8 level needs at least 2 cells per side
MIN_OPSET = 18  # torch's exporter implements its ops at 18; older ones it cannot convert to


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


def opset_range() -> tuple[int, int]:
    """The opsets :func:`export_model` writes: MIN_OPSET to the newest the onnx package knows
    (torch converts its opset-18 model up to it; below 18 the conversion fails on this
    network's axes inputs, and torch prints the trace and keeps 18)."""
    import onnx

    return MIN_OPSET, onnx.defs.onnx_opset_version()


def check_opset(opset: int | None, flag: str = "opset") -> None:
    """UserError naming ``flag`` unless ``opset`` is None (torch's default) or in
    :func:`opset_range`."""
    if opset is None:
        return
    _require("onnx")
    low, high = opset_range()
    if not low <= opset <= high:
        raise UserError(f"{flag} {opset}: the installed exporter writes opsets {low} to {high}")


def written_opset(path: str | Path) -> int | None:
    """The default-domain opset a saved ONNX model imports (None if none); reads no weights."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), None)


def save_program(program: torch.onnx.ONNXProgram, path: Path, opset: int | None = None) -> None:
    """Write an exported program to ``path`` whole or not at all.

    It is saved into a temporary folder beside ``path`` under ``path``'s name, with the
    external-data file (``<name>.data``) the exporter writes for large models, checked to
    import ``opset`` (when given), and only then moved into place: the data file first, the
    model last; an earlier data file that this model does not use is removed.

    Raises:
        WriteError (a UserError): naming ``path`` and the OS reason (a full disk); nothing is
            left and an earlier file at ``path`` is unchanged.
        UserError: the written model imports another opset than ``opset``.
    """
    data = path.with_name(path.name + ".data")
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as err:
        raise write_error(path, err) from err
    try:
        program.save(staging / path.name)
        got = written_opset(staging / path.name)
        if opset is not None and got != opset:
            raise UserError(f"opset {opset} was asked but the exporter wrote opset {got}")
        external = (staging / data.name).exists()
        if external:
            os.replace(staging / data.name, data)
        os.replace(staging / path.name, path)
        if not external:
            data.unlink(missing_ok=True)
    except OSError as err:
        if isinstance(err, UserError):
            raise
        raise write_error(path, err) from err
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def export_model(model: MultiPoint, path: str | Path, opset: int | None = None) -> Path:
    """Write ``model`` (put in eval mode) to the ONNX file ``path`` at ``opset`` (default:
    torch's, 20 in torch 2.13); returns the path.

    Raises:
        UserError: ``opset`` outside :func:`opset_range`, a bad ``path``, onnx or onnxscript
            not installed, or the write failing (nothing is left, see :func:`save_program`).
    """
    _require("onnx", "onnxscript")
    check_opset(opset)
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
    save_program(program, path, opset)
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
    on seeded random images of each (B, H, W) in ``sizes``.

    Raises:
        UserError: onnxruntime is not installed or cannot load the model (e.g. an opset newer
            than it runs).
    """
    _require("onnxruntime")
    import onnxruntime as ort

    try:
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime's own classes derive from Exception only
        why = str(err).strip().rsplit(". ", 1)[-1]  # its last sentence says why; the rest, where
        raise UserError(f"onnxruntime {ort.__version__} cannot load {path}: {why}") from err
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
