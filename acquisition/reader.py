"""Read a session folder into plain data; what cannot be trusted is excluded with its reason.

    data = read_session("sessions/2026...-sim-sandpaper")
    data.start            # the start record (dict): config, rig, steps, ground_truth, ...
    data.frames           # verified FrameEntry list, manifest order: record fields + absolute `path`
    data.events           # event records
    data.status, data.reason   # of the last stop record ("incomplete" if the last run has none)
    data.problems         # Problem(line, file, reason) for everything excluded

Excluded (each a Problem): a manifest line that is not JSON or not an object, an unknown record
type, a frame record with missing or ill-typed fields or non-finite numbers, a frame path that is
absolute, contains `..`, is not under `frames/` or resolves outside the session (symlinks), a missing
file, a size or SHA-256 mismatch, and a second valid record of the same (step, repeat). A torn last
line (a crash mid-append) is reported as a problem and ignored. A missing manifest or a first line
that is not a start record make the whole session unreadable: ValueError with one line.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from acquisition.session import FRAMES, MANIFEST

RECORD_TYPES = ("start", "frame", "event", "resume", "stop")
_NUMBER_FIELDS = ("angle_deg", "measured_deg", "exposure_s", "gain", "t_start", "t_end")


@dataclass(frozen=True)
class Problem:
    """Something excluded from a session: manifest line number (1-based) and/or file, and why."""

    line: int | None
    file: str | None
    reason: str

    def to_dict(self) -> dict[str, Any]:
        """Plain dict {line, file, reason}."""
        return {"line": self.line, "file": self.file, "reason": self.reason}

    def __str__(self) -> str:
        where = " ".join(x for x in (f"line {self.line}" if self.line else "", self.file or "") if x)
        return f"{where}: {self.reason}" if where else self.reason


@dataclass(frozen=True)
class FrameEntry:
    """A verified frame: its manifest record and the absolute path of its file."""

    record: dict[str, Any]
    path: Path
    line: int

    @property
    def step(self) -> int:
        """Visit number."""
        return int(self.record["step"])

    @property
    def repeat(self) -> int:
        """Frame number within the visit."""
        return int(self.record["repeat"])

    @property
    def key(self) -> tuple[int, int]:
        """(step, repeat)."""
        return (self.step, self.repeat)

    @property
    def angle_deg(self) -> float:
        """Commanded angle (deg)."""
        return float(self.record["angle_deg"])

    @property
    def measured_deg(self) -> float:
        """Verified read-back angle (deg)."""
        return float(self.record["measured_deg"])

    @property
    def kind(self) -> str:
        """"light" | "dark" | "reference"."""
        return str(self.record["kind"])

    @property
    def sweep(self) -> str:
        """"forward" | "return"."""
        return str(self.record["sweep"])

    @property
    def exposure_s(self) -> float:
        """Exposure time (s)."""
        return float(self.record["exposure_s"])

    @property
    def gain(self) -> float:
        """Linear gain."""
        return float(self.record["gain"])

    @property
    def sha256(self) -> str:
        """Checksum of the file."""
        return str(self.record["sha256"])

    @property
    def meta(self) -> dict[str, Any]:
        """The camera's frame metadata (pixel_format, black_level, white_level, ...)."""
        return dict(self.record.get("meta") or {})


@dataclass
class SessionData:
    """Everything a session holds that can be trusted, plus what was excluded and why."""

    path: Path
    start: dict[str, Any]
    frames: list[FrameEntry] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    resumes: list[dict[str, Any]] = field(default_factory=list)
    stops: list[dict[str, Any]] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    orphans: list[str] = field(default_factory=list)
    status: str = "incomplete"
    reason: str = ""

    @property
    def session_id(self) -> str:
        """The start record's session_id."""
        return str(self.start.get("session_id", ""))

    @property
    def config(self) -> dict[str, Any]:
        """The resolved configuration recorded at the start (plain JSON)."""
        return dict(self.start.get("config") or {})

    @property
    def ground_truth(self) -> dict[str, Any] | None:
        """Ground truth of a simulated scene, else None."""
        return self.start.get("ground_truth")

    @property
    def steps(self) -> list[dict[str, Any]]:
        """The planned frames of the start record."""
        return list(self.start.get("steps") or [])

    def frames_by_key(self) -> dict[tuple[int, int], FrameEntry]:
        """Verified frames keyed by (step, repeat)."""
        return {f.key: f for f in self.frames}

    def rejected(self) -> list[dict[str, Any]]:
        """Frame-level problems as {file, reason} (what a resume re-captures)."""
        return [{"file": p.file, "reason": p.reason} for p in self.problems if p.file]


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite number {token}")


def _parse_line(raw: bytes) -> Any:
    return json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)


def _check_frame_fields(rec: dict[str, Any]) -> str | None:
    for key in ("step", "repeat"):
        v = rec.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            return f"frame record: {key} must be a non-negative integer (got {v!r})"
    for key in _NUMBER_FIELDS:
        v = rec.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            return f"frame record: {key} must be a number (got {v!r})"
        if not math.isfinite(v):
            return f"frame record: {key} is not finite"
    if rec.get("kind") not in ("light", "dark", "reference", "white"):
        return f"frame record: unknown kind {rec.get('kind')!r}"
    if rec.get("sweep") not in ("forward", "return"):
        return f"frame record: unknown sweep {rec.get('sweep')!r}"
    if not isinstance(rec.get("file"), str) or not rec["file"]:
        return "frame record: file missing"
    b = rec.get("bytes")
    if isinstance(b, bool) or not isinstance(b, int) or b < 0:
        return f"frame record: bytes must be a non-negative integer (got {b!r})"
    s = rec.get("sha256")
    if not isinstance(s, str) or len(s) != 64 or any(c not in "0123456789abcdef" for c in s):
        return "frame record: sha256 is not 64 lowercase hex digits"
    if "meta" in rec and not isinstance(rec["meta"], dict):
        return "frame record: meta must be an object"
    for key, value in (rec.get("meta") or {}).items():  # e.g. 1e999 parses as inf
        numbers = value if isinstance(value, list) else [value]
        if any(isinstance(v, float) and not math.isfinite(v) for v in numbers):
            return f"frame record: meta.{key} is not finite"
    return None


def resolve_frame_path(root: Path, name: str) -> tuple[Path | None, str | None]:
    """Absolute path of a manifest `file` inside `root`/frames, or (None, reason) when unsafe."""
    if "\\" in name or "\x00" in name:
        return None, "file path contains a backslash or NUL"
    pure = PurePosixPath(name)
    if pure.is_absolute() or name.startswith("~"):
        return None, "file path is absolute"
    if ".." in pure.parts:
        return None, "file path escapes the session folder (..)"
    if len(pure.parts) < 2 or pure.parts[0] != FRAMES:
        return None, f"file path is not under {FRAMES}/"
    real_root = Path(os.path.realpath(root / FRAMES))
    if real_root.parent != Path(os.path.realpath(root)):
        return None, f"{FRAMES}/ resolves outside the session folder (symlink)"
    candidate = root.joinpath(*pure.parts)
    real = Path(os.path.realpath(candidate))
    if real_root != real.parent and real_root not in real.parents:
        return None, "file path resolves outside the session folder (symlink)"
    if candidate.is_symlink():
        return None, "file is a symlink"
    return candidate, None


def _sha256(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            n += len(chunk)
    return n, h.hexdigest()


def read_session(path: str | Path, verify: bool = True) -> SessionData:
    """Read `path` (a session folder); `verify=False` skips the checksums (sizes still checked)."""
    root = Path(path)
    manifest = root / MANIFEST
    if not root.is_dir():
        raise ValueError(f"{root}: not a session folder")
    if not manifest.is_file():
        raise ValueError(f"{root}: not a session (no {MANIFEST})")
    try:
        data = manifest.read_bytes()
    except OSError as exc:
        raise ValueError(f"{manifest}: cannot read: {exc}") from None
    lines = data.split(b"\n")
    torn = lines[-1] if lines else b""
    lines = lines[:-1]  # everything before the final newline is complete
    if not lines:
        raise ValueError(f"{manifest}: line 1: no complete start record")
    try:
        start = _parse_line(lines[0])
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{manifest}: line 1: not JSON ({exc})") from None
    if not isinstance(start, dict) or start.get("type") != "start":
        raise ValueError(f"{manifest}: line 1: not a start record")
    out = SessionData(path=root.resolve(), start=start)
    seen: dict[tuple[int, int], FrameEntry] = {}
    referenced: set[str] = set()
    last_run_line, last_stop_line = 1, 0
    for number, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            out.problems.append(Problem(number, None, "empty manifest line"))
            continue
        try:
            rec = _parse_line(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            out.problems.append(Problem(number, None, f"not JSON: {exc}"))
            continue
        if not isinstance(rec, dict):
            out.problems.append(Problem(number, None, "manifest line is not a JSON object"))
            continue
        kind = rec.get("type")
        if kind == "frame":
            file = rec.get("file") if isinstance(rec.get("file"), str) else None
            problem = _check_frame_fields(rec)
            if problem:
                out.problems.append(Problem(number, file, problem))
                continue
            assert file is not None
            referenced.add(file)
            target, problem = resolve_frame_path(root, file)
            if problem or target is None:
                out.problems.append(Problem(number, file, problem or "unsafe path"))
                continue
            if not target.is_file():
                out.problems.append(Problem(number, file, "frame file is missing"))
                continue
            if verify:
                size, digest = _sha256(target)
            else:
                size, digest = target.stat().st_size, rec["sha256"]
            if size != rec["bytes"]:
                out.problems.append(Problem(number, file, f"size {size} != recorded {rec['bytes']} bytes"))
                continue
            if digest != rec["sha256"]:
                out.problems.append(Problem(number, file, "SHA-256 mismatch (file changed or corrupt)"))
                continue
            entry = FrameEntry(record=rec, path=target.resolve(), line=number)
            if entry.key in seen:
                out.problems.append(
                    Problem(number, file, f"duplicate of step {entry.step} repeat {entry.repeat} "
                            f"(line {seen[entry.key].line}); first kept")
                )
                continue
            seen[entry.key] = entry
            out.frames.append(entry)
        elif kind == "event":
            out.events.append(rec)
        elif kind == "resume":
            out.resumes.append(rec)
            last_run_line = number
        elif kind == "stop":
            out.stops.append(rec)
            last_stop_line = number
            out.status = str(rec.get("status", "incomplete"))
            out.reason = str(rec.get("reason", ""))
        elif kind == "start":
            out.problems.append(Problem(number, None, "second start record"))
        else:
            out.problems.append(Problem(number, None, f"unknown record type {kind!r}"))
    if last_stop_line < last_run_line:
        out.status, out.reason = "incomplete", "no stop record after the last start/resume (crashed?)"
    if torn:
        out.problems.append(Problem(len(lines) + 1, None, "torn last line (crash mid-append); ignored"))
    frames_dir = root / FRAMES
    if frames_dir.is_dir():
        out.orphans = sorted(
            f"{FRAMES}/{p.name}" for p in frames_dir.iterdir()
            if not p.name.startswith(".") and f"{FRAMES}/{p.name}" not in referenced
        )
    return out
