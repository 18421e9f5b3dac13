from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from xspec.cli import main

from .conftest import ROOT


def test_params_check_valid(capsys) -> None:
    assert main(["params", "check", str(ROOT / "params.yaml")]) == 0
    assert "valid" in capsys.readouterr().out


def test_params_check_invalid(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        (ROOT / "params.yaml").read_text().replace("val_fraction: 0.2", "val_fraction: 0")
    )
    assert main(["params", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "split.val_fraction = 0:" in err and str(bad) in err


def test_console_script_entry_point() -> None:
    """The installed `xspec` command, as a user runs it."""
    exe = Path(sys.executable).with_name("xspec")
    out = subprocess.run(
        [str(exe), "params", "check", str(ROOT / "tests/params.tiny.yaml")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
