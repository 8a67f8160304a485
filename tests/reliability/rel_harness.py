"""Shared machinery of the reliability tests and `bench/soak.py` (loaded by path, not collected).

- `GONIO`: how to start the real `gonio` command line in a subprocess;
- `kill_capture(...)`: start `gonio capture`, SIGKILL it a chosen delay after it printed its
  session folder, and say what the kill left behind;
- `content(data)` / `content_diff(a, b)`: what must be identical between a resumed session and an
  uninterrupted one (frame bytes, angles, exposure; not times or capture counters);
- `check_one_frame_per_step(data)`: the invariants of a finished session.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
SANDPAPER = REPO / "configs" / "sim-sandpaper.toml"
GONIO = [sys.executable, "-m", "gonio.cli"]

# small frames and a fixed seed keep a sweep well under a second; the dark check stays on (the
# reference run re-captures at grazing angles, and a resumed run must make the same decisions)
KILL_OVERRIDES = (
    "scene.sensor.width=64",
    "scene.sensor.height=48",
    "scene.seed=11",
)
# meta fields that count captures or carry times: legitimately different after a resume
VOLATILE_META = ("frame_index", "t_start", "true_angle_span_deg")


def set_args(overrides: tuple[str, ...] | list[str]) -> list[str]:
    """`--set k=v` arguments."""
    out: list[str] = []
    for o in overrides:
        out += ["--set", o]
    return out


@dataclass
class KillOutcome:
    """What one SIGKILL left: folder present?, frames recorded, last stop status, exit code."""

    delay_s: float
    existed: bool
    frames_before: int
    status_before: str
    returncode: int | None
    finished_first: bool
    after_print_s: float = 0.0


def _frames_recorded(out: Path) -> int:
    try:
        return (out / "manifest.jsonl").read_bytes().count(b'"type":"frame"')
    except OSError:
        return 0


def kill_capture(config: Path, out: Path, delay_s: float, overrides: tuple[str, ...] = KILL_OVERRIDES,
                 timeout_s: float = 60.0, after_frames: int | None = None) -> KillOutcome:
    """Run `gonio capture CONFIG --out OUT`, SIGKILL it `delay_s` after it printed OUT (or, with
    `after_frames`, `delay_s` after its manifest first holds that many frame records)."""
    from acquisition.reader import read_session

    cmd = [*GONIO, "capture", str(config), "--out", str(out), "--quiet", *set_args(overrides)]
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, cwd=REPO)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # printed once the rig is built, right before capturing
        if not line.strip():
            proc.wait(timeout=timeout_s)
            raise RuntimeError(f"gonio capture printed nothing (exit {proc.returncode})")
        t_printed = time.perf_counter()
        if after_frames is not None:
            while proc.poll() is None and _frames_recorded(out) < after_frames:
                time.sleep(0.0005)
        try:
            proc.wait(timeout=delay_s)
            finished_first = True
        except subprocess.TimeoutExpired:
            finished_first = False
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=timeout_s)
        after_print_s = time.perf_counter() - t_printed
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    existed = (out / "manifest.jsonl").is_file()
    frames, status = 0, "absent"
    if existed:
        data = read_session(out)
        frames, status = len(data.frames), data.status
    return KillOutcome(delay_s, existed, frames, status, proc.returncode, finished_first, after_print_s)


def reference_run(config: Path, out: Path, overrides: tuple[str, ...] = KILL_OVERRIDES) -> float:
    """An uninterrupted `gonio capture` subprocess; returns the wall time of its capture() (s), as
    printed on its last stderr line, i.e. the window in which a kill hits the session."""
    import re

    cmd = [*GONIO, "capture", str(config), "--out", str(out), "--quiet", *set_args(overrides)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"reference run failed (exit {proc.returncode}): {proc.stderr[-300:]}")
    m = re.search(r"; ([0-9.]+) s\s*$", proc.stderr)
    if not m:
        raise RuntimeError(f"no capture time in {proc.stderr[-200:]!r}")
    return float(m.group(1))


def content(data: Any) -> dict[tuple[int, int], dict[str, Any]]:
    """Per planned frame: everything that must survive a kill and resume unchanged."""
    out = {}
    for f in data.frames:
        rec = f.record
        meta = {k: v for k, v in (rec.get("meta") or {}).items() if k not in VOLATILE_META}
        out[f.key] = {
            "sha256": rec["sha256"],
            "bytes": rec["bytes"],
            **{k: rec[k] for k in ("angle_deg", "measured_deg", "kind", "sweep", "exposure_s", "gain")},
            "meta": meta,
        }
    return out


def content_diff(a: Any, b: Any) -> list[str]:
    """Differences in content between two sessions (empty = identical)."""
    ca, cb = content(a), content(b)
    problems = []
    if set(ca) != set(cb):
        problems.append(f"frames present in only one session: {sorted(set(ca) ^ set(cb))}")
    for key in sorted(set(ca) & set(cb)):
        for field, va in ca[key].items():
            if cb[key][field] != va:
                problems.append(f"step {key[0]} repeat {key[1]}: {field} differs")
    return problems


def check_one_frame_per_step(data: Any) -> list[str]:
    """Invariants of a finished session: complete, one verified frame per planned frame, no problem."""
    problems = []
    if data.status != "complete":
        problems.append(f"status {data.status!r} ({data.reason})")
    planned = sorted((s["step"], s["repeat"]) for s in data.steps)
    got = sorted(f.key for f in data.frames)
    if got != planned:
        problems.append(f"frames {got} != planned {planned}")
    if data.problems:
        problems.append(f"problems: {[str(p) for p in data.problems]}")
    return problems


# --- in-process runs -------------------------------------------------------------------------------

SMALL_SCENE: dict[str, Any] = {"seed": 5, "sensor": {"width": 64, "height": 48, "supersampling": 1},
                               "geometry": {"mm_per_px": 1.5}}


def small_config(plan: dict[str, Any] | None = None, stage: dict[str, Any] | None = None,
                 camera: dict[str, Any] | None = None, overrides: tuple[str, ...] = (),
                 scene: dict[str, Any] | None = None) -> Any:
    """A RootConfig on the simulated rig (ideal stage, tiny frames, sim clock)."""
    from gonio.config import apply_overrides, validate_config

    data: dict[str, Any] = {
        "scene": scene if scene is not None else SMALL_SCENE,
        "stage": {"backend": "sim", "dynamics": "ideal", **(stage or {})},
        "camera": {"backend": "sim", **(camera or {})},
        "plan": {"settle_s": 0.02, "fsync": False, **(plan or {})},
    }
    return validate_config(apply_overrides(data, overrides), "<reliability>")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """`gonio ARGV` in this process: (exit code, stdout, stderr)."""
    import contextlib
    import io

    from gonio.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse
            rc = int(exc.code or 0)
    return rc, out.getvalue(), err.getvalue()


def clean_error(rc: int, stderr: str, code: int = 2) -> list[str]:
    """Why (rc, stderr) is not a clean refusal: exit `code`, exactly one line, no traceback."""
    problems = []
    lines = [line for line in stderr.splitlines() if line.strip()]
    if rc != code:
        problems.append(f"exit code {rc}, expected {code}")
    if len(lines) != 1:
        problems.append(f"{len(lines)} lines on stderr: {stderr[:300]!r}")
    if "Traceback" in stderr:
        problems.append("traceback on stderr")
    return problems


# --- bad sessions ------------------------------------------------------------------------------------

ANALYSIS_OVERRIDES = (
    "scene.sensor.width=96",
    "scene.sensor.height=72",
    "scene.geometry.mm_per_px=0.6",
    "scene.seed=2",
    'analysis.models=["lambert"]',
)


def make_session(out: Path, raw: bool = False) -> Path:
    """A small complete session of the sandpaper scene (PNG16 frames, or DNG with raw=True)."""
    extra = ("scene.sensor.output=\"dng\"",) if raw else ()
    rc, _, err = run_cli(["capture", str(SANDPAPER), "--out", str(out), "--quiet",
                          *set_args(ANALYSIS_OVERRIDES + extra)])
    if rc != 0:
        raise RuntimeError(f"could not record the test session: {err}")
    return out


def _lines(session: Path) -> list[bytes]:
    return (session / "manifest.jsonl").read_bytes().split(b"\n")[:-1]


def _write_lines(session: Path, lines: list[bytes]) -> None:
    (session / "manifest.jsonl").write_bytes(b"".join(line + b"\n" for line in lines))


def _frame_line_index(session: Path, k: int) -> int:
    import json

    frames = [i for i, line in enumerate(_lines(session)) if json.loads(line).get("type") == "frame"]
    return frames[k]


def edit_record(session: Path, k: int, **changes: Any) -> None:
    """Change fields of the k-th frame record (a value of ... deletes the field)."""
    import json

    lines = _lines(session)
    i = _frame_line_index(session, k)
    rec = json.loads(lines[i])
    for key, value in changes.items():
        if value is ...:
            rec.pop(key, None)
        else:
            rec[key] = value
    lines[i] = json.dumps(rec).encode()
    _write_lines(session, lines)


def raw_line(session: Path, k: int, text: bytes) -> None:
    """Replace the k-th frame record by raw bytes (not necessarily JSON)."""
    lines = _lines(session)
    lines[_frame_line_index(session, k)] = text
    _write_lines(session, lines)


def frame_file(session: Path, k: int) -> Path:
    """The file of the k-th frame record."""
    import json

    return session / json.loads(_lines(session)[_frame_line_index(session, k)])["file"]


def replace_frame(session: Path, k: int, payload: bytes) -> None:
    """Overwrite the k-th frame file and re-record its size and checksum (a bad file recorded as if good)."""
    import hashlib

    path = frame_file(session, k)
    path.write_bytes(payload)
    edit_record(session, k, bytes=len(payload), sha256=hashlib.sha256(payload).hexdigest())


def _png_header_only(width: int, height: int) -> bytes:
    import struct
    import zlib

    def chunk(tag: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(tag + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _small_png(width: int, height: int) -> bytes:
    import numpy as np

    from sim.encode import encode_png

    rng = np.random.default_rng(0)
    return encode_png((1000 + rng.integers(0, 500, size=(height, width))).astype(np.uint16))


def _symlink_outside(session: Path, k: int) -> None:
    path = frame_file(session, k)
    outside = session.parent / f"outside-{session.name}{path.suffix}"
    outside.write_bytes(path.read_bytes())
    path.unlink()
    path.symlink_to(outside)


def _symlink_inside(session: Path, k: int) -> None:
    path = frame_file(session, k)
    other = frame_file(session, k + 1)
    path.unlink()
    path.symlink_to(other.name)
    edit_record(session, k, bytes=other.stat().st_size, sha256=_sha(other))


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _flip_byte(session: Path, k: int) -> None:
    path = frame_file(session, k)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _insert_line(session: Path, text: bytes, at: int = 3) -> None:
    lines = _lines(session)
    lines.insert(at, text)
    _write_lines(session, lines)


def _duplicate(session: Path, k: int) -> None:
    lines = _lines(session)
    lines.append(lines[_frame_line_index(session, k)])
    _write_lines(session, lines)


def _start_config(session: Path, text_from: bytes, text_to: bytes) -> None:
    lines = _lines(session)
    assert text_from in lines[0]
    lines[0] = lines[0].replace(text_from, text_to, 1)
    _write_lines(session, lines)


K = 3  # the frame every frame-level corruption damages (5 deg: bright, inside every fit)

# name -> (raw session?, corruption, outcome, fragment of the reason)
# outcome "excluded": the analysis runs without that frame and its report names the reason;
# outcome "refused": a one-line ValueError (exit 2) before anything is computed.
BAD_SESSIONS: dict[str, tuple[bool, Any, str, str]] = {
    "line-not-json": (False, lambda s: _insert_line(s, b'{"type": "frame", "step": 3,'),
                      "excluded", "not JSON"),
    "line-not-object": (False, lambda s: _insert_line(s, b"[1, 2, 3]"), "excluded", "not a JSON object"),
    "line-binary": (False, lambda s: _insert_line(s, b"\xff\xfe\x00garbage"), "excluded", "not JSON"),
    "frame-record-torn": (False, lambda s: raw_line(s, K, b'{"type":"frame","step":3,"rep'),
                          "excluded", "not JSON"),
    "absolute-path": (False, lambda s: edit_record(s, K, file="/etc/passwd"), "excluded", "absolute"),
    "home-path": (False, lambda s: edit_record(s, K, file="~/x.png"), "excluded", "absolute"),
    "dotdot-path": (False, lambda s: edit_record(s, K, file="frames/../manifest.jsonl"),
                    "excluded", "escapes"),
    "dotdot-outside": (False, lambda s: edit_record(s, K, file="../../etc/passwd"), "excluded", "escapes"),
    "not-under-frames": (False, lambda s: edit_record(s, K, file="manifest.jsonl"),
                         "excluded", "not under frames/"),
    "backslash-path": (False, lambda s: edit_record(s, K, file="frames\\..\\..\\x.png"),
                       "excluded", "backslash"),
    "symlink-outside": (False, lambda s: _symlink_outside(s, K), "excluded", "outside the session"),
    "symlink-inside": (False, lambda s: _symlink_inside(s, K), "excluded", "symlink"),
    "checksum-mismatch": (False, lambda s: _flip_byte(s, K), "excluded", "SHA-256 mismatch"),
    "size-mismatch": (False, lambda s: _append_byte(s, K), "excluded", "size"),
    "missing-frame": (False, lambda s: frame_file(s, K).unlink(), "excluded", "missing"),
    "duplicate-record": (False, lambda s: _duplicate(s, K), "excluded", "duplicate"),
    "nan-angle": (False, lambda s: raw_line(s, K, _nan_line(s, K, "measured_deg", "NaN")),
                  "excluded", "non-finite"),
    "inf-exposure": (False, lambda s: raw_line(s, K, _nan_line(s, K, "exposure_s", "1e999")),
                     "excluded", "not finite"),
    "inf-meta": (False, lambda s: raw_line(s, K, _nan_line(s, K, "meta", _META.replace("4095", "1e999"))),
                 "excluded", "meta.white_level is not finite"),
    "nan-meta": (False, lambda s: raw_line(s, K, _nan_line(s, K, "meta", _META.replace("64", "NaN"))),
                 "excluded", "non-finite"),
    "bool-step": (False, lambda s: edit_record(s, K, step=True), "excluded", "step"),
    "negative-bytes": (False, lambda s: edit_record(s, K, bytes=-1), "excluded", "bytes"),
    "bad-sha-format": (False, lambda s: edit_record(s, K, sha256="xyz"), "excluded", "sha256"),
    "unknown-kind": (False, lambda s: edit_record(s, K, kind="bright"), "excluded", "kind"),
    "odd-dimensions": (False, lambda s: replace_frame(s, K, _small_png(32, 24)), "excluded", "15 deg"),
    "not-an-image": (False, lambda s: replace_frame(s, K, b"\x89PNG\r\n\x1a\n" + b"\x00" * 500),
                     "refused", "not a decodable image"),
    "absurd-dimensions": (False, lambda s: replace_frame(s, K, _png_header_only(200_000, 200_000)),
                          "refused", "not a decodable image"),
    "raw-truncated": (True, lambda s: replace_frame(s, K, frame_file(s, K).read_bytes()[:-3000]),
                      "refused", "RAW"),
    "raw-zero-filled": (True, lambda s: replace_frame(s, K, bytes(frame_file(s, K).stat().st_size)),
                        "refused", "RAW"),
    "raw-zero-tail": (True, lambda s: replace_frame(s, K, _zero_tail(s, K)),
                      "refused", "all zero"),
    "start-not-json": (False, lambda s: _write_lines(s, [b"{oops", *_lines(s)[1:]]), "refused", "line 1"),
    "start-not-start": (False, lambda s: _write_lines(s, _lines(s)[1:]), "refused", "line 1"),
    "empty-manifest": (False, lambda s: (s / "manifest.jsonl").write_bytes(b""), "refused", "line 1"),
    "no-manifest": (False, lambda s: (s / "manifest.jsonl").unlink(), "refused", "manifest"),
    "inf-in-config": (False, lambda s: _start_config(s, _ANALYSIS, _ANALYSIS.replace(b"0.0", b"1e999")),
                      "refused", "reference_angle_deg"),
    "unknown-model-in-config": (False, lambda s: _start_config(s, _ANALYSIS,
                                                               _ANALYSIS.replace(b"lambert", b"lamber")),
                                "refused", "lamber"),
    "all-frames-missing": (False, lambda s: [p.unlink() for p in (s / "frames").iterdir()],
                           "refused", "no readable frames"),
}
# corruptions that leave frame K readable (a foreign line; a second record; the analysis excludes it)
KEEPS_FRAME_K = ("line-not-json", "line-not-object", "line-binary", "duplicate-record", "odd-dimensions")
_META = '{"pixel_format":"linear16","black_level":64,"white_level":4095}'
_ANALYSIS = b'"analysis":{"models":["lambert"],"reference_angle_deg":0.0'


def _zero_tail(session: Path, k: int) -> bytes:
    data = frame_file(session, k).read_bytes()
    return data[:-2000] + bytes(2000)


def _append_byte(session: Path, k: int) -> None:
    path = frame_file(session, k)
    path.write_bytes(path.read_bytes() + b"x")


def _nan_line(session: Path, k: int, key: str, literal: str) -> bytes:
    import json

    rec = json.loads(_lines(session)[_frame_line_index(session, k)])
    rec[key] = "__X__"
    return json.dumps(rec).replace('"__X__"', literal).encode()


# --- bad configs -----------------------------------------------------------------------------------

_BASE = "<sandpaper>"  # the shipped sim-sandpaper.toml, written next to the session

# name -> (config text or _BASE, --set overrides, fragments the one-line error must contain)
BAD_CONFIGS: dict[str, tuple[str, tuple[str, ...], tuple[str, ...]]] = {
    "malformed-table": ("[plan\nstep = 5\n", (), ("malformed TOML", "line 1")),
    "malformed-value": ("[plan]\nstep = five\n", (), ("plan.step", "malformed TOML", "line 2")),
    "duplicate-table": ("[plan]\nstep = 5\n[plan]\nstop = 45\n", (), ("malformed TOML", "plan")),
    "not-utf8": ("\udcff\udcfe[plan]", (), ("cannot read",)),
    "unknown-section": (_BASE, ("plna.step=3",), ("plna", "unknown key", "did you mean 'plan'")),
    "unknown-key": (_BASE, ("plan.stpe=3",), ("plan.stpe", "unknown key", "did you mean 'step'")),
    "unknown-nested-key": (_BASE, ("scene.sensor.widht=64",), ("scene.sensor.widht", "did you mean 'width'")),
    "unknown-backend": (_BASE, ('stage.backend="dynamixl"',), ("stage.backend", "did you mean 'dynamixel'")),
    "wrong-type-str": (_BASE, ('plan.step="five"',), ("plan.step", "valid number")),
    "wrong-type-float-for-int": (_BASE, ("scene.sensor.width=64.5",), ("scene.sensor.width", "integer")),
    "wrong-type-table": (_BASE, ("plan.step={a=1}",), ("plan.step", "valid number")),
    "wrong-type-bool": (_BASE, ("plan.fsync=3",), ("plan.fsync", "boolean")),
    "wrong-type-list": (_BASE, ("plan.stop=[1,2]",), ("plan.stop", "valid number")),
    "step-zero": (_BASE, ("plan.step=0",), ("plan.step", "greater than 0")),
    "step-negative": (_BASE, ("plan.step=-5",), ("plan.step", "greater than 0")),
    "step-tiny": (_BASE, ("plan.step=1e-7",), ("plan.step", "frames")),
    "stop-beyond-limits": (_BASE, ("plan.stop=120",), ("plan.stop", "stage limits")),
    "start-below-limits": (_BASE, ("plan.start=-5",), ("plan.start", "stage limits")),
    "stop-below-start": (_BASE, ("plan.start=50", "plan.stop=10"), ("plan", "below start")),
    "negative-exposure": (_BASE, ("camera.exposure_s=-0.01",), ("camera.exposure_s", "greater than 0")),
    "zero-gain": (_BASE, ("camera.gain=0",), ("camera.gain", "greater than 0")),
    "nan-value": (_BASE, ("plan.step=nan",), ("plan.step", "not a finite number")),
    "inf-value": (_BASE, ("analysis.reference_angle_deg=inf",), ("analysis.reference_angle_deg", "finite")),
    "probability-above-one": (_BASE, ("stage.faults.no_reply=1.5",), ("stage.faults.no_reply", "less than")),
    "unknown-model": (_BASE, ('scene.material.model="fresnel-ruff"',), ("scene.material", "unknown model",
                                                                        "did you mean 'fresnel-rough'")),
    "unknown-parameter": (_BASE, ("scene.material.params.nn=1.5",), ("scene.material", "no parameter 'nn'")),
    "parameter-out-of-range": (_BASE, ("scene.material.params.n=0.5",), ("scene.material", "parameter n")),
    "unknown-analysis-model": (_BASE, ('analysis.models=["oren-nayr"]',), ("analysis.models", "oren-nayar")),
    "unknown-fixed-param": (_BASE, ("analysis.fixed_params.sloep=0.3",), ("analysis.fixed_params", "slope")),
    "absurd-sensor": (_BASE, ("scene.sensor.width=100000", "scene.sensor.height=100000"),
                      ("scene.sensor", "pixels")),
    "black-above-white": (_BASE, ("scene.sensor.bit_depth=8", "scene.sensor.black_level=300"),
                          ("scene.sensor", "black_level")),
    "bad-override": (_BASE, ("plan.step",), ("--set plan.step", "dotted.key=value")),
    "missing-file": (None, (), ("no such file",)),  # type: ignore[dict-item]
}


def write_config(folder: Path, name: str) -> Path:
    """The config file of BAD_CONFIGS[name] (the shipped sandpaper config for _BASE)."""
    text = BAD_CONFIGS[name][0]
    path = folder / f"{name}.toml"
    if text is None:
        return path  # does not exist
    if text == _BASE:
        text = SANDPAPER.read_text()
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    return path


def check_bad_config(folder: Path, name: str, command: str = "capture") -> list[str]:
    """Why `gonio COMMAND` on BAD_CONFIGS[name] is not a clean refusal (empty list = clean)."""
    _, overrides, fragments = BAD_CONFIGS[name]
    path = write_config(folder, name)
    out = folder / f"{name}-session"
    argv = [command, str(path), *set_args(overrides)]
    if command == "capture":
        argv += ["--out", str(out), "--quiet"]
    else:
        argv += ["--no-frame"]
    rc, stdout, err = run_cli(argv)
    problems = clean_error(rc, err, code=2)
    where = () if fragments[0].startswith("--set") else (str(path),)  # a bad --set names itself
    problems += [f"missing {f!r} in {err.strip()!r}" for f in (*where, *fragments) if f not in err]
    if out.exists():
        problems.append("a session folder was created")
    if stdout.strip():
        problems.append(f"something started: {stdout.strip()[:100]!r}")
    return problems


def check_bad_session(base: Path, work: Path, name: str, cli: bool = False) -> list[str]:
    """Why `gonio analyze` of BAD_SESSIONS[name] (applied to a copy of `base`) is not a clean
    exclusion or refusal (empty list = clean). Without `cli` the analysis runs in-process without
    the HTML report (the slow part, unchanged by what is excluded)."""
    import json
    import shutil

    from acquisition.reader import read_session
    from gonio.commands.analyze import analyze_session

    _, corrupt, outcome, fragment = BAD_SESSIONS[name]
    session = work / name
    shutil.copytree(base, session, symlinks=True)
    corrupt(session)
    report_dir = work / f"{name}-report"
    if cli:
        rc, _, err = run_cli(["analyze", str(session), "--out", str(report_dir)])
        if outcome == "refused":
            return clean_error(rc, err) + ([] if fragment in err else [f"missing {fragment!r} in {err!r}"])
        if rc != 0:
            return [f"exit {rc}: {err[-300:]!r}"]
    else:
        try:
            analyze_session(session, report_dir, html=False)
        except ValueError as exc:
            text = str(exc)
            if outcome != "refused":
                return [f"refused, expected an exclusion: {text}"]
            bad = [] if fragment in text else [f"missing {fragment!r} in {text!r}"]
            return bad + (["more than one line"] if "\n" in text else [])
        if outcome == "refused":
            return ["not refused"]
    report = json.loads((report_dir / "report.json").read_text())
    warnings = report.get("warnings") or []
    problems = [] if any(fragment in w for w in warnings) else [f"no warning names {fragment!r}"]
    data = read_session(session)
    if name not in KEEPS_FRAME_K and K in {f.step for f in data.frames}:
        problems.append(f"frame {K} was used")
    return problems


# --- the pty Dynamixel: true positions, late replies (servo) ------------------------------------------

def pty_config(port: str, seed: int = 0, timeout_s: float = 0.02, retries: int = 4) -> Any:
    """A small capture config on the pty Dynamixel at `port` (sim camera, 64x48, 0..90 deg by 5)."""
    from gonio.config import validate_config

    return validate_config({
        "scene": {"seed": seed, "sensor": {"width": 64, "height": 48}},
        "stage": {"backend": "dynamixel", "port": port, "timeout_s": timeout_s, "retries": retries,
                  "retry_backoff_s": 0.002},
        "camera": {"backend": "sim"},
        "plan": {"settle_s": 0.0, "poll_s": 0.002, "fsync": False},
    }, "<reliability>")


def watch_true_position(rig: Any, dev: Any) -> None:
    """Make the simulated camera expose at the emulator's TRUE position (its servo, not the register
    the driver reads), so that every recorded frame's meta["true_angle_deg"] is the truth."""
    stage = rig.stage
    rig.camera.angle_source = lambda: stage.pulses_to_deg(dev.device.true_position_pulses())


def true_angle_report(data: Any, tol: float = 0.2) -> dict[str, Any]:
    """Per recorded frame, the true angle during the exposure (meta true_angle_deg, both ends of
    true_angle_span_deg) against the commanded and the recorded measured angle."""
    frames = off = 0
    worst_cmd = worst_meas = 0.0
    bad: list[str] = []
    for f in data.frames:
        span = f.meta.get("true_angle_span_deg") or [f.meta["true_angle_deg"]] * 2
        d_cmd = max(abs(a - f.angle_deg) for a in span)
        d_meas = max(abs(a - f.measured_deg) for a in span)
        frames += 1
        worst_cmd, worst_meas = max(worst_cmd, d_cmd), max(worst_meas, d_meas)
        if d_cmd > tol or d_meas > tol:
            off += 1
            bad.append(f"step {f.step}: commanded {f.angle_deg}, measured {f.measured_deg:.3f}, true {span}")
    return {"frames": frames, "off": off, "max_cmd": worst_cmd, "max_meas": worst_meas, "bad": bad}


def audit_stage(stage: Any, dev: Any, offset: int) -> dict[str, int]:
    """sim.dxl.audit of what a traced DynamixelStage accepted against what the emulator sent."""
    from sim.dxl.audit import audit_replies

    accepted = [(k, pkt.error, pkt.params) for k, pkt in stage.trace]
    return audit_replies(accepted, dev.device.reply_log, offset, stage.cfg.timeout_s)


def traced_pty_rig(cfg: Any, dev: Any) -> tuple[Any, int]:
    """(rig, emulator packet offset) with a DynamixelStage that traces what it accepts, the camera
    exposing at the emulator's true position."""
    from rig.clock import WallClock
    from rig.dynamixel import DynamixelStage
    from rig.protocols import Rig
    from sim.camera import SimCamera

    dev.device.reply_log = []
    offset = dev.device.counts["packets"]
    clock = WallClock()
    stage = DynamixelStage(cfg.stage, clock, trace=True)
    camera = SimCamera(cfg.scene, cfg.camera, stage.angle, clock)
    rig = Rig(stage=stage, camera=camera, clock=clock)
    watch_true_position(rig, dev)
    return rig, offset
