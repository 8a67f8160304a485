"""Reliability rows for RAW files, disk faults and Ctrl-C (`bench/soak.py` appends `markdown()`).

Every row comes from the run that writes it:

1. Real RAW files (`../shared/data/raw/`: a Kodak DC50 KDC and ExifTool's pixel-stripped RAWs of
   12 formats, plus an ordinary TIFF), each through every decode path: capture
   (`rig.raw_decode.decode_raw`, what the raw-folder camera runs), analysis
   (`analysis.frames.read_raw_cfa`, `analysis.raw_window.raw_window_mean`), and as frame 3 of a
   recorded RAW session given to the analysis (excluded with its reason, or used).
2. Disk: every raw operation of the session writer (rel_harness.faulty_disk) failing at each of its
   calls, in a new session and in a resume, as a full disk (ENOSPC), a read-only remount (EROFS) and
   a single failing call (EIO); survived = an OSError naming the errno, a session that reads back
   valid, and a resume that completes it with nothing half-written.
3. Ctrl-C, first and second press, at every step of a sweep (move, settle, capture, write, manifest
   append, recorded) at its first, a middle and its last frame (rel_harness.interrupt_at).

    python bench/soak_files.py      # prints the Markdown
"""

from __future__ import annotations

import errno
import shutil
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RAW_DIR = ROOT / ".." / "shared" / "data" / "raw"


def harness() -> Any:
    """tests/reliability/rel_harness.py, loaded once (shared with bench/soak.py)."""
    if "rel_harness" in sys.modules:
        return sys.modules["rel_harness"]
    import importlib.util

    path = ROOT / "tests" / "reliability" / "rel_harness.py"
    spec = importlib.util.spec_from_file_location("rel_harness", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["rel_harness"] = module
    spec.loader.exec_module(module)
    return module


def _verdict(fn: Any) -> str:
    try:
        out = fn()
    except ValueError as exc:  # InvalidRawError and every other refusal of ours
        return f"refused: {str(exc).split(': ', 1)[-1]}"
    except Exception as exc:  # anything else escaping is a bug the table must show
        return f"ESCAPED {type(exc).__name__}: {exc}"
    return f"accepted ({out})"


def _shape(a: Any) -> str:
    return f"{a.shape[1]}x{a.shape[0]}"


def raw_file_rows(work: Path) -> list[dict[str, str]]:
    """One row per real file: the verdict of each decode path and of the analysis of a session."""
    import contextlib
    import io

    from analysis.frames import read_raw_cfa
    from analysis.raw_window import raw_window_mean
    from gonio.commands.analyze import analyze_session
    from rig.raw_decode import decode_raw

    h = harness()
    if not RAW_DIR.is_dir():
        return []
    base = h.make_session(work / "raw-base", raw=True)
    rows = []
    for path in sorted(RAW_DIR.iterdir()):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            capture = _verdict(lambda p=path: _shape(decode_raw(p.read_bytes(), p.name).cfa))
            cfa = _verdict(lambda p=path: _shape(read_raw_cfa(p)[0]))
            window = _verdict(lambda p=path: f"mean {raw_window_mean(p).mean:.4f}")
        session = work / f"session-{path.name}"
        shutil.copytree(base, session)
        h.replace_frame(session, h.K, path.read_bytes())
        report = analyze_session(session, work / f"report-{path.name}", html=False)
        name = h.frame_file(session, h.K).name
        excluded = [w for w in report.warnings if w.startswith(f"frame excluded: {name} ")]
        in_session = f"excluded: {excluded[0].split('deg): ', 1)[-1]}" if excluded else "used"
        rows.append({"file": path.name, "capture": capture, "read_raw_cfa": cfa, "raw_window_mean": window,
                     "session": in_session, "stderr": err.getvalue().strip()})
    return rows


def disk_matrix(work: Path) -> dict[str, Any]:
    """Injected and survived failures per (writer operation, syscall), over every case."""
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from gonio import backends

    h = harness()
    cfg = h.small_config(plan={"start": 0, "stop": 20, "step": 10})
    injected: Counter[tuple[str, str]] = Counter()
    survived: Counter[tuple[str, str]] = Counter()
    runs = 0
    bad: list[str] = []
    base = h.interrupted_session(cfg, work / "disk-base", at=18)
    for err, mode in ((errno.ENOSPC, "full"), (errno.EROFS, "full"), (errno.EIO, "once")):
        for resume in (False, True):
            counter = h.faulty_disk(1 << 30, err)
            probe = work / f"disk-count-{err}-{mode}-{resume}"
            if resume:
                shutil.copytree(base, probe)
            capture(cfg, backends.build_rig(cfg), probe / ("" if resume else "s"), resume=resume,
                    writer_cls=counter)
            for at in range(counter.ops):
                runs += 1
                path = work / f"disk-{err}-{mode}-{resume}-{at}"
                if resume:
                    shutil.copytree(base, path)
                else:
                    path = path / "s"
                writer = h.faulty_disk(at, err, mode)
                ok = True
                try:
                    capture(cfg, backends.build_rig(cfg), path, resume=resume, writer_cls=writer)
                    ok = False
                except OSError as exc:
                    ok = exc.errno == err
                failed = {(phase, kind) for _, kind, phase, fail in writer.log if fail}
                if path.exists():
                    data = read_session(path)
                    ok &= {p.reason for p in data.problems} <= {"torn last line (crash mid-append); ignored"}
                writer.free()
                result = capture(cfg, backends.build_rig(cfg), path, resume=path.exists(), writer_cls=writer)
                final = read_session(path, verify=True)
                ok &= result.status == "complete" and h.check_one_frame_per_step(final) == []
                ok &= h.left_half_written(path) == []
                for key in failed:
                    injected[key] += 1
                    survived[key] += ok
                if not ok:
                    bad.append(f"{errno.errorcode[err]} {mode} {'resume' if resume else 'new'} op {at}")
    return {"injected": injected, "survived": survived, "runs": runs, "bad": bad}


def ctrl_c_matrix(work: Path) -> dict[str, Any]:
    """Points tried and clean outcomes per (phase, presses)."""
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from gonio import backends

    h = harness()
    plan = {"start": 0, "stop": 20, "step": 10, "frames_per_angle": 2}
    cfg = h.small_config(plan=plan)
    ref_path = work / "ctrl-c-ref"
    capture(cfg, backends.build_rig(cfg), ref_path)
    reference = read_session(ref_path, verify=True)
    tried: dict[tuple[str, int], int] = defaultdict(int)
    clean: dict[tuple[str, int], int] = defaultdict(int)
    frames: dict[tuple[str, int], list[int]] = defaultdict(list)
    bad = []
    for phase in h.CTRL_C_PHASES:
        per_visit = 1 if phase in ("move", "settle") else 2
        for presses in (1, 2):
            for occurrence in (0, per_visit, 3 * per_visit - 1):
                out = h.interrupt_at(cfg, work / f"ctrl-c-{phase}-{presses}-{occurrence}", phase, occurrence,
                                     presses, reference)
                tried[(phase, presses)] += 1
                ok = out.hit and out.problems == []
                clean[(phase, presses)] += ok
                frames[(phase, presses)].append(out.frames_before)
                if not ok:
                    bad.append(f"{phase} x{presses} at {occurrence}: {out.problems}")
    return {"tried": tried, "clean": clean, "frames": frames, "bad": bad}


def markdown(work: Path | None = None) -> str:
    """Run the three parts and return their Markdown sections."""
    own = work is None
    work = Path(tempfile.mkdtemp(prefix="goniorig-soak-files-")) if work is None else work / "files"
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        raw = raw_file_rows(work)
        t_raw = time.perf_counter() - t0
        disk = disk_matrix(work)
        t_disk = time.perf_counter() - t0 - t_raw
        ctrl = ctrl_c_matrix(work)
        t_ctrl = time.perf_counter() - t0 - t_raw - t_disk
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)
    lines = ["", "## Real RAW files", ""]
    if not raw:
        lines.append(f"Skipped: {RAW_DIR} not found.")
    else:
        lines += [
            f"Every file of `../shared/data/raw/` ({len(raw)}) through each decode path, and as frame 3 "
            "(15 deg) of a recorded RAW session (sandpaper scene, DNG) given to the analysis, which must "
            f"exclude it with its reason and analyse the rest ({t_raw:.0f} s). Accepted shows the mosaic "
            "read (width x height: a 768x512 KDC, not its 96x64 thumbnail); refused shows our one-line "
            "reason. Third-party stderr lines printed meanwhile: "
            f"{sum(1 for r in raw if r['stderr'])} files.",
            "",
            "| file | capture (raw-folder decode) | analysis read_raw_cfa | analysis raw_window_mean | "
            "in a session |",
            "|---|---|---|---|---|",
        ]
        for r in raw:
            lines.append(f"| {r['file']} | {r['capture']} | {r['read_raw_cfa']} | {r['raw_window_mean']} | "
                         f"{r['session']} |")
    inj, sur = disk["injected"], disk["survived"]
    ops = sorted({p for p, _ in inj}, key=["create", "open_existing", "write_frame", "append"].index)
    kinds = [k for k in harness().SYSCALLS if any((p, k) in inj for p in ops)]
    lines += [
        "",
        "## Disk: every raw writer syscall failing at each of its calls",
        "",
        f"{disk['runs']} runs ({t_disk:.0f} s): each raw operation of the session writer failing at each of "
        "its calls, in a new 3-frame session and in the resume of an interrupted one (torn last line, "
        "stale temp file), as a full disk (ENOSPC: that call and all later ones fail), a read-only "
        "remount (EROFS, the same) and a single failing call (EIO). A cell is survived/injected: the "
        "runs in which that syscall failed inside that writer operation, survived = OSError with the "
        "errno, the session reads back valid, `--resume` completes it, nothing half-written. A "
        "failing call's cleanup (unlink of the temp file, ftruncate of a torn line) fails too on a "
        "full disk. The frames folder is fsynced after every rename (write_frame / fsync_dir).",
        "",
        "| writer operation | " + " | ".join(kinds) + " |",
        "|---|" + "---|" * len(kinds),
    ]
    for p in ops:
        cells = [f"{sur[(p, k)]}/{inj[(p, k)]}" if (p, k) in inj else "-" for k in kinds]
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    lines += [f"- NOT survived: {b}" for b in disk["bad"][:10]]
    lines += [
        "",
        "## Ctrl-C at every step of a sweep",
        "",
        f"A 3-visit x 2-frame sweep with the two-stage handler installed; SIGINT raised in the process at "
        f"the first, a middle and the last instance of each step ({t_ctrl:.0f} s). Clean = no frame "
        "recorded twice, the session reads back without problems, the stage torque off, and "
        "`--resume` completes it to the same frame bytes, angles and meta as an uninterrupted run. "
        "First press: the frame in progress is finished, then the run stops; second: it stops at once "
        "(a frame whose manifest line was not yet acknowledged is cut back and re-captured).",
        "",
        "| step | presses | points | clean | frames recorded at the stop |",
        "|---|---|---|---|---|",
    ]
    for (phase, presses), n in ctrl["tried"].items():
        got = ", ".join(map(str, ctrl["frames"][(phase, presses)]))
        lines.append(f"| {phase} | {presses} | {n} | {ctrl['clean'][(phase, presses)]} | {got} |")
    lines += [f"- NOT clean: {b}" for b in ctrl["bad"][:10]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    print(markdown())
