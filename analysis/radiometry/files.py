"""Calibration files on disk: the `file:PATH` config values, the SHA-256 that identifies a file in
a report, and the atomic, never-overwriting write both calibrations use."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

PREFIX = "file:"


def file_path(value: str, key: str) -> Path:
    """The PATH of a `file:PATH` config value; ValueError naming `key` otherwise."""
    if not isinstance(value, str) or not value.startswith(PREFIX) or not value[len(PREFIX) :].strip():
        raise ValueError(f"{key}: expected 'file:PATH' (got {value!r})")
    return Path(value[len(PREFIX) :].strip()).expanduser()


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_new(path: Path, data: bytes) -> None:
    """Write `data` to a new file `path` (temporary file, fsync, rename); FileExistsError-free:
    ValueError when `path` exists (a calibration is never overwritten)."""
    path = Path(path)
    if path.exists():
        raise ValueError(f"{path}: already exists; a calibration file is never overwritten")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
