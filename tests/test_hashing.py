"""crbridge.hashing: file content hashes for cache keys and provenance."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from crbridge.hashing import sha256_file


def test_sha256_file_equals_the_hash_of_the_bytes(tmp_path: Path) -> None:
    data = bytes(range(256)) * 9000  # > 2 MiB: several read blocks
    path = tmp_path / "model.bin"
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()
    assert sha256_file(str(path)) == sha256_file(path)
    path.write_bytes(data + b"x")  # one byte more: another hash
    assert sha256_file(path) != hashlib.sha256(data).hexdigest()


def test_missing_file_is_an_os_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        sha256_file(tmp_path / "nope.fmu")
