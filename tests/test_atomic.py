"""xspec.atomic: a failed write leaves nothing partial and the earlier output intact."""

from __future__ import annotations

from pathlib import Path

import pytest

from xspec.atomic import WriteError, atomic_dir, atomic_path
from xspec.errors import UserError


def test_atomic_path_replaces_only_when_complete(tmp_path: Path) -> None:
    out = tmp_path / "out.txt"
    out.write_text("old")
    with atomic_path(out) as tmp:
        tmp.write_text("new")
        assert out.read_text() == "old"
    assert out.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_full_disk_one_error_names_the_path_nothing_left(full_disk: Path) -> None:
    out = full_disk / "big.bin"
    out.write_bytes(b"earlier")
    with pytest.raises(WriteError) as err, atomic_path(out) as tmp:
        tmp.write_bytes(b"x" * 200_000)
    assert isinstance(err.value, UserError)
    assert str(err.value) == f"cannot write {out}: No space left on device"
    assert out.read_bytes() == b"earlier"
    assert sorted(p.name for p in full_disk.iterdir()) == ["big.bin"]


def test_atomic_dir_keeps_the_earlier_folder_on_failure(full_disk: Path) -> None:
    out = full_disk / "run"
    out.mkdir()
    (out / "overlay.png").write_bytes(b"earlier")
    with pytest.raises(WriteError, match="No space left on device"), atomic_dir(out) as tmp:
        (tmp / "homography.json").write_text("{}")
        (tmp / "overlay.png").write_bytes(b"x" * 200_000)
    assert sorted(p.name for p in out.iterdir()) == ["overlay.png"]
    assert (out / "overlay.png").read_bytes() == b"earlier"
    assert sorted(p.name for p in full_disk.iterdir()) == ["run"]


def test_atomic_dir_replaces_the_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "stale.png").write_text("old")
    with atomic_dir(out) as tmp:
        (tmp / "homography.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["homography.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
