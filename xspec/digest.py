"""Content digests of files: what a run read, by content, not by path or size."""

from __future__ import annotations

import hashlib
from pathlib import Path


def file_digest(path: str | Path) -> str:
    """The MD5 of a file's bytes (DVC's hash of a file), read in chunks."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "md5").hexdigest()
