"""Errors a user can cause, and the one way entry points report them."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


class UserError(Exception):
    """A problem with the user's input (params, files, images): reported in one line, no trace."""


def reports_user_errors(main: Callable[..., T]) -> Callable[..., T | int]:
    """Wrap an entry point so a :class:`UserError` prints ``error: ...`` and returns exit code 2."""

    @functools.wraps(main)
    def wrapper(*args: object, **kwargs: object) -> T | int:
        try:
            return main(*args, **kwargs)
        except UserError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2

    return wrapper
