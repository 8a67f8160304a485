"""Disk faults: out of space (ENOSPC), a read-only target (EROFS) and a single failing operation
(EIO), injected at every raw file-system operation of the session writer (mkdir, open, write,
fsync, directory fsync, rename, ftruncate, unlink: rel_harness.faulty_disk), in a new session and
in a resume, and, where this process may mount one, on a real tiny tmpfs.

Expected: the session stays valid up to the last complete frame (every recorded frame verified),
the error says what happened (OSError; `gonio capture` exits 1 with one line), nothing is
half-written (no temp file, no torn manifest line), and after the space is freed `--resume`
completes the sweep with one frame per planned step.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest
from rel_harness import faulty_disk, interrupted_session, left_half_written  # noqa: E402 (conftest)

from acquisition.capture import capture
from acquisition.reader import read_session
from gonio import backends

PLAN = {"start": 0, "stop": 20, "step": 10}  # 3 frames


def _writer(at: int, err: int, mode: str = "full") -> type:
    return faulty_disk(at, err, mode)


def _count_ops(cfg, path: Path) -> int:
    Writer = _writer(1 << 30, errno.ENOSPC)
    capture(cfg, backends.build_rig(cfg), path, writer_cls=Writer)
    return Writer.ops


def _nothing_half_written(path: Path) -> None:
    assert left_half_written(path) == []


def _valid_so_far(path: Path, strict: bool) -> None:
    """Valid up to the last complete frame, every frame verified; a full disk may also have kept the
    append from cutting its torn line back (the reader ignores it, a resume cuts it)."""
    if not path.exists():
        return
    data = read_session(path)
    problems = [p.reason for p in data.problems]
    assert problems == [] if strict else set(problems) <= {"torn last line (crash mid-append); ignored"}
    assert data.status in ("incomplete", "aborted") or (data.status == "complete" and len(data.frames) == 3)
    assert [f.step for f in data.frames] == list(range(len(data.frames)))


# (errno, mode): a full disk (that op and every later one fail), a read-only remount (the same), and
# a single failing operation (EIO; the cleanup that follows it works)
CASES = [(errno.ENOSPC, "full"), (errno.EROFS, "full"), (errno.EIO, "once")]


@pytest.mark.parametrize(("err", "mode"), CASES, ids=["ENOSPC-full", "EROFS-full", "EIO-once"])
def test_disk_failing_at_every_operation_leaves_a_valid_session_and_resume_completes(
    small_config, tmp_path, err, mode
):
    cfg = small_config(plan=PLAN)
    total = _count_ops(cfg, tmp_path / "count" / "s")
    assert total > 20
    failed: set[tuple[str, str]] = set()
    for at in range(total):
        path = tmp_path / f"at{at:02d}" / "s"  # the parent does not exist yet: mkdir(parents) is an op
        Writer = _writer(at, err, mode)
        rig = backends.build_rig(cfg)
        with pytest.raises(OSError) as info:
            capture(cfg, rig, path, writer_cls=Writer)
        assert info.value.errno == err and os.strerror(err) in str(info.value)
        assert rig.stage.servo.torque is False  # torque off on the way out
        failed |= {(phase, kind) for _, kind, phase, fail in Writer.log if fail}
        if mode == "once":
            _nothing_half_written(path)  # the cleanup after the failure worked
        _valid_so_far(path, strict=mode == "once")
        Writer.free()  # space freed (or the disk remounted read-write)
        resume = path.exists()
        result = capture(cfg, backends.build_rig(cfg), path, resume=resume, writer_cls=Writer)
        assert result.status == "complete", (at, result.reason)
        _nothing_half_written(path)
        final = read_session(path)
        assert final.status == "complete" and final.problems == []
        assert sorted(f.key for f in final.frames) == [(0, 0), (1, 0), (2, 0)]
    # every raw operation was made to fail in every writer operation that performs it
    expected = {
        ("create", k) for k in ("mkdir", "open", "write", "fsync", "fsync_dir", "rename")
    } | {("write_frame", k) for k in ("open", "write", "fsync", "rename", "fsync_dir")} | {
        ("append", k) for k in ("write", "fsync")
    }
    if mode == "full":  # the cleanup after a failure fails too
        expected |= {("write_frame", "unlink"), ("write_frame", "ftruncate"), ("append", "ftruncate")}
    assert expected <= failed, sorted(expected - failed)


@pytest.mark.parametrize(("err", "mode"), CASES, ids=["ENOSPC-full", "EROFS-full", "EIO-once"])
def test_disk_failing_at_every_operation_of_a_resume(small_config, tmp_path, err, mode):
    """The resume of a session with a torn last line and a stale temp file: open, ftruncate (the
    torn line), fsync, unlink (the temp file), then frames and records, each failing in turn."""
    cfg = small_config(plan=PLAN)
    base = interrupted_session(cfg, tmp_path / "base", at=18)
    count = tmp_path / "count"
    shutil.copytree(base, count)
    Counter = _writer(1 << 30, err)
    capture(cfg, backends.build_rig(cfg), count, resume=True, writer_cls=Counter)
    total = Counter.ops
    failed: set[tuple[str, str]] = set()
    for at in range(total):
        path = tmp_path / f"at{at:02d}"
        shutil.copytree(base, path)
        Writer = _writer(at, err, mode)
        with pytest.raises(OSError) as info:
            capture(cfg, backends.build_rig(cfg), path, resume=True, writer_cls=Writer)
        assert info.value.errno == err
        failed |= {(phase, kind) for _, kind, phase, fail in Writer.log if fail}
        data = read_session(path)  # still readable: the recorded frames survive
        assert {p.reason for p in data.problems} <= {"torn last line (crash mid-append); ignored"}
        Writer.free()
        result = capture(cfg, backends.build_rig(cfg), path, resume=True, writer_cls=Writer)
        assert result.status == "complete", (at, result.reason)
        _nothing_half_written(path)
        final = read_session(path)
        assert final.status == "complete" and final.problems == []
        assert sorted(f.key for f in final.frames) == [(0, 0), (1, 0), (2, 0)]
    expected = {("open_existing", k) for k in ("open", "ftruncate", "fsync", "unlink")}
    assert expected <= failed, sorted(expected - failed)


def test_the_frames_folder_is_fsynced_after_every_rename(small_config, tmp_path):
    cfg = small_config(plan=PLAN)
    Writer = _writer(1 << 30, errno.ENOSPC)
    capture(cfg, backends.build_rig(cfg), tmp_path / "s", writer_cls=Writer)
    calls = [kind for _, kind, phase, _ in Writer.log if phase == "write_frame"]
    renames = [i for i, k in enumerate(calls) if k == "rename"]
    assert len(renames) == 3
    assert all(calls[i + 1] == "fsync_dir" for i in renames)  # before the manifest line is written


# --- a real, tiny, mounted file system (skipped where this process may not mount) -----------------

def _mount(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                          capture_output=True, timeout=10)
    return proc.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", str(path)], capture_output=True, timeout=10)


@pytest.fixture
def tiny_fs(tmp_path):
    """mount(options) -> path of a fresh tmpfs; unmounted afterwards."""
    mounted: list[Path] = []

    def mount(options: str) -> Path:
        path = tmp_path / f"fs-{uuid.uuid4().hex[:6]}"
        if not _mount(path, options):
            pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
        mounted.append(path)
        return path

    yield mount
    for path in mounted:
        _umount(path)


def test_real_disk_full_exits_1_with_one_line_then_resume_after_freeing_space(harness, tiny_fs):
    h = harness
    fs = tiny_fs("size=64k")
    out = fs / "s"
    args = [str(h.SANDPAPER), "--quiet", *h.set_args(h.KILL_OVERRIDES)]
    rc, _, err = h.run_cli(["capture", *args, "--out", str(out)])
    assert h.clean_error(rc, err, code=1) == [] and "No space left on device" in err, err
    _nothing_half_written(out)
    data = read_session(out)
    assert data.problems == [] and 0 < len(data.frames) < len(data.steps)
    subprocess.run(["mount", "-o", "remount,size=8m", str(fs)], check=True, capture_output=True)
    rc, _, err = h.run_cli(["capture", *args, "--resume", str(out)])
    assert rc == 0, err
    assert h.check_one_frame_per_step(read_session(out)) == []


def test_real_read_only_target_exits_1_with_one_line_and_creates_nothing(harness, tiny_fs):
    h = harness
    fs = tiny_fs("ro,size=1m")
    rc, _, err = h.run_cli(["capture", str(h.SANDPAPER), "--quiet", "--out", str(fs / "s"),
                            *h.set_args(h.KILL_OVERRIDES)])
    assert h.clean_error(rc, err, code=1) == [] and "Read-only file system" in err, err
    assert list(fs.iterdir()) == []

