"""benchmarks/estimator_stress.py at a few trials: the table and the verdict lines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from .conftest import ROOT


def test_stress_benchmark_runs_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "stress.json"
    result = subprocess.run(
        [
            sys.executable, "benchmarks/estimator_stress.py", "--n", "200", "--trials", "2",
            "--outliers", "0.3", "0.8", "--json", str(out),
        ],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.strip().splitlines()
    names = ["lo_ransac", "opencv_ransac", "magsac", "prosac"]
    names += [f"weighted:{e}" for e in ("lo_ransac", "magsac", "prosac")]
    rows = [line.split(" | ") for line in lines if line.startswith("| ") and "%" in line]
    assert [(r[0][2:], r[1]) for r in rows] == [(n, s) for n in names for s in ("30 %", "80 %")]
    assert all(r[2].endswith("/2") for r in rows)
    verdicts = [line for line in lines if line.startswith("verdict: ")]
    # the weighted default against weighted MAGSAC++, every classical estimator but MAGSAC++,
    # then the params' classical default (MAGSAC++ itself) last
    assert len(verdicts) == 5 and lines[-1] == verdicts[-1]
    assert verdicts[0].startswith("verdict: weighted:prosac vs weighted:magsac at 30/80 %")
    assert [v.split(" vs ")[0] for v in verdicts[1:]] == [
        "verdict: lo_ransac",
        "verdict: opencv_ransac",
        "verdict: prosac",
        "verdict: magsac",
    ]
    assert verdicts[-1].startswith("verdict: magsac vs magsac at 30/80 % outliers: CPU time 1.00x")
    assert verdicts[-1].endswith("-> PASS")  # the same calls, failures equal
    assert all(v.endswith(("-> PASS", "-> FAIL")) for v in verdicts)
    saved = json.loads(out.read_text())
    assert saved["default"] == "magsac" and set(saved["results"]) == set(names)
    cell = saved["results"]["magsac"]["0.8"]
    assert set(cell) == {"trials", "failures", "cpu_ms", "cpu_ms_p90", "ace_px"}
    assert cell["trials"] == 2
