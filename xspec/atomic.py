"""Writing outputs so that a failure (a full disk, a kill) leaves nothing partial behind.

Every writer goes through :func:`atomic_path`: the caller writes a temporary file beside the
target, which replaces the target only when it is complete. On any error the temporary file
(and a DuckDB write-ahead log beside it) is removed, the earlier target is left as it was, and
an ``OSError`` becomes one :class:`~xspec.errors.UserError` naming the path and the OS reason.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from xspec.errors import UserError


class WriteError(UserError, OSError):
    """An output that could not be written; names the path and the OS reason."""


def write_error(path: str | Path, err: OSError) -> WriteError:
    """The one-line error of a failed write of ``path``."""
    reason = err.strerror or str(err)
    return WriteError(f"cannot write {path}: {reason}")


# Errors that say the disk refused a write, whatever the writer (Python, DuckDB, HDF5).
FULL = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)


def is_write_refused(err: BaseException) -> bool:
    """Whether ``err`` is the disk refusing a write (full, over quota, read-only), also when a
    library reports it as its own error with the OS message inside (DuckDB's IOException)."""
    if isinstance(err, OSError) and err.errno in FULL:
        return True
    return any(os.strerror(code) in str(err) for code in FULL)


def refused_reason(err: BaseException) -> str:
    """The OS reason of a refused write, e.g. "No space left on device"."""
    if isinstance(err, OSError) and err.errno in FULL:
        return os.strerror(err.errno)
    return next((os.strerror(c) for c in FULL if os.strerror(c) in str(err)), str(err))


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`); returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def _leftovers(tmp: Path) -> tuple[Path, ...]:
    return (tmp, tmp.with_name(tmp.name + ".wal"))


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` to write; it replaces ``path`` if the block succeeds.

    ``suffix`` ends the temporary name (some writers pick the format by it, e.g. ``.png``).

    Raises:
        WriteError: an OSError while writing or replacing (the disk full, a folder not
            writable); the temporary file is gone and ``path`` is unchanged.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent
        )
        os.close(fd)
    except OSError as err:
        raise write_error(path, err) from err
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as err:
        _remove(tmp)
        if isinstance(err, UserError):
            raise
        raise write_error(path, err) from err
    except BaseException:
        _remove(tmp)
        raise


def _remove(tmp: Path) -> None:
    for leftover in _leftovers(tmp):
        with contextlib.suppress(OSError):
            leftover.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """A temporary folder beside ``path`` to fill; it replaces the folder ``path`` (and what
    was in it) if the block succeeds, and is removed otherwise, ``path`` unchanged.

    Raises:
        WriteError: as :func:`atomic_path`.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as err:
        raise write_error(path, err) from err
    old = path.with_name(f".{path.name}.old")
    try:
        yield tmp
        if old.exists():
            shutil.rmtree(old)
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if old.exists() and not path.exists():
            os.replace(old, path)
        if isinstance(err, UserError):
            raise
        raise write_error(path, err) from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
