"""bf16 autocast of the learned networks where native (xspec.model.precision, evaluate.bf16)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from xspec.methods.learned import Learned
from xspec.methods.registry import build_method
from xspec.model import precision
from xspec.model.io import save_weights
from xspec.model.network import MultiPoint
from xspec.params import EvaluateMethod


@pytest.fixture
def weights(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "m.pt"
    save_weights(path, MultiPoint(width=0.25).eval())
    return path


@pytest.fixture
def image():
    return np.random.default_rng(0).random((64, 96), dtype=np.float32)


def _cpu_flags(monkeypatch, flags: set[str]) -> None:
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))


@pytest.mark.parametrize(
    ("flags", "native"),
    [({"avx2", "fma"}, False), ({"avx512f", "avx512_bf16"}, True), ({"amx_bf16"}, True)],
)
def test_native_cpu_bf16_from_flags(monkeypatch, flags, native) -> None:
    _cpu_flags(monkeypatch, flags)
    assert precision.native_bf16("cpu") is native
    assert precision.uses_bf16("native", "cpu") is native
    assert precision.uses_bf16("never", "cpu") is False
    assert precision.uses_bf16("always", "cpu") is True


def test_cpu_flags_read_from_proc_cpuinfo() -> None:
    flags = precision.cpu_flags()
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        pytest.skip("no /proc/cpuinfo")
    assert flags and all(flag in text for flag in flags)


def test_native_without_native_bf16_is_fp32_bit_for_bit(monkeypatch, weights, image) -> None:
    _cpu_flags(monkeypatch, {"avx2"})
    off = Learned(weights, threshold=0.0, bf16="never")(image)
    native = Learned(weights, threshold=0.0, bf16="native")(image)
    np.testing.assert_array_equal(native.keypoints, off.keypoints)
    np.testing.assert_array_equal(native.descriptors, off.descriptors)
    assert torch.equal(native.dense["logits"], off.dense["logits"])


def test_bf16_autocast_runs_the_network_in_bf16(weights, image) -> None:
    fp32 = Learned(weights, threshold=0.0, bf16="never")(image)
    bf16 = Learned(weights, threshold=0.0, bf16="always")(image)
    for key in ("logits", "descriptors"):
        assert bf16.dense[key].dtype == torch.float32
        # bf16 keeps 8 significant bits: the outputs move, but only by bf16's rounding.
        assert not torch.equal(bf16.dense[key], fp32.dense[key])
        scale = fp32.dense[key].abs().max()
        assert (bf16.dense[key] - fp32.dense[key]).abs().max() <= 0.1 * scale
    assert bf16.descriptors.dtype == np.float32 and len(bf16) > 0


def test_build_method_passes_evaluate_bf16(monkeypatch, weights) -> None:
    _cpu_flags(monkeypatch, {"amx_bf16"})
    spec = EvaluateMethod(kind="learned", source=str(weights), pipelines=["classical"])
    assert build_method("m", spec, True, "native").bf16 is True
    assert build_method("m", spec, True).bf16 is False
