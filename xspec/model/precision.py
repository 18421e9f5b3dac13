"""Inference precision: bf16 autocast where the hardware computes bf16 natively, fp32 elsewhere.

``evaluate.bf16`` picks the mode of the learned methods' networks:

- ``never``: fp32 everywhere (the default until the study's rule is measured on a native host:
  at most one of 48 test pairs may change at 10 px, docs/performance.md);
- ``native``: bf16 autocast on CUDA devices that support it and on CPUs with AMX or
  AVX-512-BF16 (``amx_bf16`` / ``avx512_bf16`` in ``/proc/cpuinfo``), fp32 on the rest, where
  bf16 is emulated and slower (13 s per 512 x 640 image on an AVX2 EPYC, 8x fp32's time);
- ``always``: bf16 autocast on any device (for tests and measurements, not for speed).
"""

from __future__ import annotations

import contextlib
from functools import cache

import torch

from xspec.params import Bf16Mode

CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@cache
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` computes bf16 natively (CUDA's own check; CPU: AMX or AVX-512-BF16)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return any(flag in cpu_flags() for flag in CPU_BF16_FLAGS)
    return False


def uses_bf16(mode: Bf16Mode, device: torch.device | str) -> bool:
    """Whether networks on ``device`` run under bf16 autocast in ``mode``."""
    return mode == "always" or (mode == "native" and native_bf16(device))


def inference_autocast(
    mode: Bf16Mode, device: torch.device | str
) -> contextlib.AbstractContextManager:
    """bf16 autocast on ``device`` where ``mode`` asks for it there, else a null context."""
    device = torch.device(device)
    if not uses_bf16(mode, device):
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
