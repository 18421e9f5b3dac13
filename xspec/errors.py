"""Errors a user can cause, and the one way entry points report them."""

from __future__ import annotations

import errno
import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


class UserError(Exception):
    """A problem with the user's input (params, files, images): reported in one line, no trace."""


def reports_user_errors(main: Callable[..., T]) -> Callable[..., T | int]:
    """Wrap an entry point so a :class:`UserError`, or a write the disk refused, prints
    ``error: ...`` and returns exit code 2."""

    @functools.wraps(main)
    def wrapper(*args: object, **kwargs: object) -> T | int:
        try:
            return main(*args, **kwargs)
        except UserError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except OSError as err:
            # A disk that refuses a write (full, over quota, read-only) is the user's to fix:
            # one line naming the file, as for the writers that say so themselves.
            if err.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
                raise
            where = f" {err.filename}" if err.filename else ""
            print(f"error: cannot write{where}: {os.strerror(err.errno)}", file=sys.stderr)
            return 2

    return wrapper


def check_output_file(path: str | Path, flag: str) -> Path:
    """``path`` as a file to (over)write: its folder must exist and be writable, and it must not
    be a folder itself; UserError naming ``flag`` otherwise. Creates nothing."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a folder; give the file to write")
    if not parent.is_dir():
        raise UserError(f"{flag} {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UserError(f"{flag} {path}: not writable")
    return path


def check_output_dir(path: str | Path, flag: str) -> Path:
    """``path`` as a folder to write into (created later if missing): it must not be a file,
    and its nearest existing folder must be writable; UserError naming ``flag`` otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file, not a folder")
    existing = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    if not os.access(existing, os.W_OK):
        raise UserError(f"{flag} {path}: {existing} is not writable")
    return path
