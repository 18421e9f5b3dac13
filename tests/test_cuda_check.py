"""The prepared CUDA check, run on the CPU so that it cannot rot where no GPU is at hand."""

from __future__ import annotations

import subprocess
import sys

from .conftest import ROOT


def test_cuda_check_runs_its_checks_on_the_cpu() -> None:
    result = subprocess.run(
        [
            sys.executable, "benchmarks/cuda_check.py", "--device", "cpu", "--width", "0.125",
            "--size", "64", "80", "--repeats", "1",
        ],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert (
        "1. inference" in out
        and "2. fine-tuning step" in out
        and "3. DDP, one process, gloo" in out
    )
    assert "weights changed, losses finite" in out and "True" in out.split("weights changed")[1]
    assert "all checks passed" in out
