"""Content hashes of files, for cache keys and provenance (which model file a result came from)."""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["sha256_file"]


def sha256_file(path: str | Path) -> str:
    """SHA-256 hex digest of a file's bytes, read in 1 MiB blocks.

    Parameters
    ----------
    path
        The file.

    Raises
    ------
    OSError
        The file cannot be read (callers decide what that means for them).
    """
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
