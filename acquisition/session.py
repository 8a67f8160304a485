"""The session writer: an append-only `manifest.jsonl` plus `frames/`, crash-safe at every instant.

Format: docs/session-format.md. Writing order (each step completes before the next):

1. creation: the folder is assembled under a hidden temporary name next to the target (start record
   written and fsynced) and renamed into place, so a session either exists with its start record or
   does not exist at all; a target that exists and is not empty is refused (`SessionExistsError`);
2. a frame: bytes -> `frames/.NAME.tmp`, flushed and fsynced, renamed to `frames/NAME` (never over
   an existing file: a taken name gets an `_aN` suffix);
3. the frames folder is fsynced, so the rename is on disk before anything refers to it (a power
   loss can no longer drop a rename whose manifest line survived; should a file still go missing,
   the reader excludes its record with that reason and a resume re-captures it: every record
   carries the size and SHA-256 of its bytes, so no bad frame can pass for a good one);
4. only then its manifest line is appended and fsynced. A failed or interrupted append is cut back
   to the last complete line (ftruncate), so the manifest never holds half a record that a later
   append would bury; if even that fails, the reader ignores a torn last line and `open_existing`
   cuts it off before appending.

A frame file without a manifest line is an orphan: ignored by the reader, re-captured on resume.
One process at a time writes a session (an exclusive `flock` on the manifest).

Every raw file-system operation (open, write, fsync, directory fsync, rename, ftruncate, unlink,
mkdir) goes through a `_sys_*` method so that fault-injection tests can subclass the writer and
raise, e.g., `OSError(errno.ENOSPC, ...)` at any chosen point (tests/reliability/test_rel_disk.py).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
import re
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.protocols import Frame

MANIFEST = "manifest.jsonl"
FRAMES = "frames"
_SUFFIX = re.compile(r"^\.[A-Za-z0-9]{1,8}$")


class SessionExistsError(ValueError):
    """The target folder already holds something: a session is never overwritten."""


class SessionLockedError(ValueError):
    """Another process is writing this session."""


def to_json_safe(value: Any) -> Any:
    """Plain JSON types: numpy scalars/arrays unwrapped, tuples as lists, non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): to_json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json_safe(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if hasattr(value, "tolist"):  # numpy scalar or array
        return to_json_safe(value.tolist())
    if isinstance(value, Path):
        return str(value)
    return str(value)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy scalar or array
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(type(value).__name__)


def encode_line(record: dict[str, Any]) -> bytes:
    """One manifest line: compact JSON (no NaN/inf: those become null) plus a newline."""
    try:
        text = json.dumps(record, separators=(",", ":"), allow_nan=False, default=_json_default)
    except (ValueError, TypeError):  # a non-finite float or an exotic type: clean, then encode
        text = json.dumps(to_json_safe(record), separators=(",", ":"), allow_nan=False)
    return (text + "\n").encode()


def frame_name(step: int, repeat: int, kind: str, angle_deg: float, suffix: str) -> str:
    """File name of a frame under frames/, e.g. `003_00_light_15.00deg.png`."""
    if not _SUFFIX.match(suffix):
        raise ValueError(f"frame suffix {suffix!r}: expected a dot and 1-8 letters/digits")
    return f"{step:03d}_{repeat:02d}_{kind}_{angle_deg:.2f}deg{suffix.lower()}"


@dataclass(frozen=True)
class Reopened:
    """What `SessionWriter.open_existing` repaired: bytes cut from a torn last line, stale temp files."""

    torn_tail_bytes: int
    removed_temp: tuple[str, ...]


class SessionWriter:
    """Appends records and frames to one session folder (see the module docstring)."""

    def __init__(self, path: Path, fsync: bool = True) -> None:
        """Use `create` or `open_existing`; this only binds the folder."""
        self.path = Path(path)
        self.manifest_path = self.path / MANIFEST
        self.frames_path = self.path / FRAMES
        self.fsync = fsync
        self._fd: int | None = None
        self._size = 0
        self.frames_written = 0

    # --- raw operations (fault-injection seams) -------------------------------------------------
    def _sys_write(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]

    def _sys_fsync(self, fd: int) -> None:
        if self.fsync:
            os.fsync(fd)

    def _sys_fsync_dir(self, path: Path) -> None:
        if not self.fsync:
            return
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _sys_rename(self, src: Path, dst: Path) -> None:
        os.rename(src, dst)

    def _sys_open(self, path: Path, flags: int, mode: int = 0o644) -> int:
        return os.open(path, flags, mode)

    def _sys_ftruncate(self, fd: int, size: int) -> None:
        os.ftruncate(fd, size)

    def _sys_unlink(self, path: Path) -> None:
        os.unlink(path)

    def _sys_mkdir(self, path: Path, parents: bool = False) -> None:
        if parents:
            path.mkdir(parents=True, exist_ok=True)
        else:
            path.mkdir()

    # --- lifecycle -------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, start: dict[str, Any], fsync: bool = True) -> SessionWriter:
        """Create a new session whose first line is `start`; SessionExistsError if `path` is taken."""
        self = cls(Path(path), fsync=fsync)
        target = self.path
        if target.exists() and (not target.is_dir() or any(target.iterdir())):
            raise SessionExistsError(f"{target}: already exists; a session is never overwritten")
        if not target.parent.is_dir():
            self._sys_mkdir(target.parent, parents=True)
        tmp = target.parent / f".{target.name}.creating-{os.getpid()}-{secrets.token_hex(4)}"
        self._sys_mkdir(tmp)
        try:
            self._sys_mkdir(tmp / FRAMES)
            data = encode_line(start)
            fd = self._sys_open(tmp / MANIFEST, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            try:
                self._sys_write(fd, data)
                self._sys_fsync(fd)
            finally:
                os.close(fd)
            self._sys_fsync_dir(tmp)
            try:
                self._sys_rename(tmp, target)  # replaces only an empty folder
            except OSError as exc:
                if exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
                    raise SessionExistsError(
                        f"{target}: already exists; a session is never overwritten"
                    ) from None
                raise
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._sys_fsync_dir(target.parent)
        self._open_manifest()
        return self

    @classmethod
    def open_existing(cls, path: str | Path, fsync: bool = True) -> tuple[SessionWriter, Reopened]:
        """Open a session for appending (resume): lock it, cut a torn last line, drop temp files."""
        self = cls(Path(path), fsync=fsync)
        if not self.manifest_path.is_file():
            raise ValueError(f"{self.path}: not a session (no {MANIFEST})")
        self._open_manifest()
        assert self._fd is not None
        try:
            size = os.fstat(self._fd).st_size
            torn = 0
            if size and not self._ends_with_newline(size):
                with open(self.manifest_path, "rb") as fh:
                    data = fh.read()
                if not data.endswith(b"\n"):
                    keep = data.rfind(b"\n") + 1
                    torn = len(data) - keep
                    self._sys_ftruncate(self._fd, keep)
                    self._sys_fsync(self._fd)
                    size = keep
            self._size = size
            removed = []
            if not self.frames_path.is_dir():
                self._sys_mkdir(self.frames_path)
            for tmp in sorted(self.frames_path.glob(".*.tmp")):
                if tmp.is_file() and not tmp.is_symlink():
                    self._sys_unlink(tmp)
                    removed.append(tmp.name)
        except BaseException:
            self.close()
            raise
        return self, Reopened(torn, tuple(removed))

    def _ends_with_newline(self, size: int) -> bool:
        with open(self.manifest_path, "rb") as fh:
            fh.seek(size - 1)
            return fh.read(1) == b"\n"

    def _open_manifest(self) -> None:
        fd = self._sys_open(self.manifest_path, os.O_WRONLY | os.O_APPEND)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise SessionLockedError(f"{self.path}: another process is writing this session") from None
        self._fd = fd
        self._size = os.fstat(fd).st_size

    def close(self) -> None:
        """Release the lock and the manifest; safe to call twice."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- records ---------------------------------------------------------------------------------
    def append(self, record: dict[str, Any]) -> None:
        """Append one manifest line and fsync it; on any failure the line is cut back off."""
        if self._fd is None:
            raise ValueError(f"{self.path}: session writer is closed")
        data = encode_line(record)
        try:
            self._sys_write(self._fd, data)
            self._sys_fsync(self._fd)
        except BaseException:
            try:
                self._sys_ftruncate(self._fd, self._size)
            except OSError:
                pass  # the reader ignores a torn last line; open_existing cuts it
            raise
        self._size += len(data)

    def write_frame(self, fields: dict[str, Any], frame: Frame, sha256: str | None = None) -> dict[str, Any]:
        """Store `frame` atomically, then append its record (`fields` + file, bytes, sha256, meta).

        `fields` must hold step, repeat, kind and angle_deg (used for the file name); `sha256` may
        pass the payload's digest when the caller already computed it. Returns the record written.
        """
        if not isinstance(frame.payload, bytes | bytearray | memoryview) or len(frame.payload) == 0:
            raise ValueError(f"frame of step {fields.get('step')}: empty payload")
        payload = bytes(frame.payload)
        name = frame_name(fields["step"], fields["repeat"], fields["kind"], fields["angle_deg"], frame.suffix)
        final = self.frames_path / name
        attempt = 0
        while os.path.lexists(final):  # never overwrite: an orphan or a rejected frame keeps its bytes
            attempt += 1
            stem, dot, ext = name.rpartition(".")
            final = self.frames_path / f"{stem}_a{attempt}{dot}{ext}"
        tmp = self.frames_path / f".{final.name}.tmp"
        if os.path.lexists(tmp):
            self._sys_unlink(tmp)
        fd = self._sys_open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            try:
                self._sys_write(fd, payload)
                self._sys_fsync(fd)
            finally:
                os.close(fd)
            self._sys_rename(tmp, final)
        except BaseException:
            try:
                self._sys_unlink(tmp)
            except OSError:
                pass  # the next open_existing removes a stale temp file
            raise
        # the rename is on disk before the manifest refers to it (a failure here leaves an orphan:
        # a complete file without a manifest line, ignored by the reader, re-captured on resume)
        self._sys_fsync_dir(self.frames_path)
        record = {"type": "frame", **fields}
        record["file"] = f"{FRAMES}/{final.name}"
        record["bytes"] = len(payload)
        record["sha256"] = sha256 or hashlib.sha256(payload).hexdigest()
        record["meta"] = dict(frame.meta)
        self.append(record)
        self.frames_written += 1
        return record

    def event(self, level: str, kind: str, message: str, t: float, **extra: Any) -> None:
        """Append an event (level "info" | "warning" | "fault")."""
        self.append({"type": "event", "level": level, "kind": kind, "message": message, "t": t, **extra})

    def resume(self, t: float, verified: int, rejected: list[dict[str, Any]], **extra: Any) -> None:
        """Append a resume record."""
        self.append({"type": "resume", "t": t, "verified": verified, "rejected": rejected, **extra})

    def stop(self, status: str, reason: str, t: float) -> None:
        """Append a stop record ("complete" | "interrupted" | "aborted")."""
        self.append({"type": "stop", "status": status, "reason": reason, "t": t})
