"""benchmarks/predict_speed.py on the tiny study's test pairs: its table and the last line."""

from __future__ import annotations

import importlib.util
import json
import math

import pytest

from .conftest import ROOT


@pytest.fixture(scope="module")
def bench():
    path = ROOT / "benchmarks/predict_speed.py"
    spec = importlib.util.spec_from_file_location("predict_speed", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parts_add_up_to_the_total_and_the_last_line_names_the_worst(
    bench, small_study: dict, tmp_path, capsys
) -> None:
    kinds = ["sift", "orb", "xfeat_rot", "ours_both_rot"]
    result = bench.main([
        "--pairs", "1", "--split", str(small_study["split"]),
        "--params", str(small_study["params"]), "--kinds", *kinds, "--out", str(tmp_path),
        "--json", str(tmp_path / "speed.json"),
    ])  # fmt: skip
    lines = capsys.readouterr().out.strip().splitlines()
    assert set(result["kinds"]) == set(kinds)
    for name, r in result["kinds"].items():
        assert r["pairs"] == 1
        assert set(r["parts"]) == set(bench.PARTS)
        assert all(v >= -1e-3 for v in r["parts"].values()), (name, r["parts"])
        assert math.isclose(sum(r["parts"].values()), r["total"], rel_tol=0.02, abs_tol=1e-3)
        assert r["parts"]["forward"] > 0 and r["ratio"] == pytest.approx(
            r["total"] / r["parts"]["forward"]
        )
    assert result["kinds"]["ours_both_rot"]["parts"]["matching"] > 0
    assert json.loads((tmp_path / "speed.json").read_text())["kinds"].keys() == set(kinds)
    assert any(line.startswith("sift ") for line in lines)
    worst = max(result["kinds"], key=lambda k: result["kinds"][k]["ratio"])
    assert lines[-1] == (
        f"worst predict/forward ratio {result['kinds'][worst]['ratio']:.2f} (method {worst})"
    )
