"""Reliability soak (`make soak`): faults injected and survived, kill points, bad inputs.

Writes `bench/RELIABILITY.md`. Parts, all on the simulated rig:

1. Soak: a 0..90 deg sweep in 5 deg steps repeated 200 times with 5 % dropped replies and 1 % CRC
   errors per status packet, through the Dynamixel Protocol 2.0 emulator on a pty and the real
   driver (`rig.dynamixel` over the SDK's PortHandler, wall clock), each run with its own
   fault seed; then the same on the simulated stage (sim clock). A run counts as a failure when it
   does not complete or any recorded frame was exposed where the servo truly was not: the camera
   exposes at the emulator's TRUE position (its servo model, not the register the driver reads),
   and every frame's true angle is compared with its commanded and its recorded measured angle.
   Every reply the driver accepted is audited against what the emulator sent (sim.dxl.audit).
2. Other fault kinds: bursts of dropped replies, camera dropped/black/stale frames, stall,
   hardware alert (then REBOOT), vanished port, ENOSPC/EROFS at every raw writer operation, damaged
   RAW files in raw-folder: each injected, and whether it was survived or cleanly aborted and resumed
   (with the emulator's torque register read after every abort on the pty). Then every section of
   ROW_SECTIONS (late replies, ...), each adding rows to the same table.
3. Kill and resume: `gonio capture` SIGKILLed at random instants, then `gonio capture --resume`;
   each resumed session compared with an uninterrupted run (same seed).
4. Bad input: every config of rel_harness.BAD_CONFIGS through `gonio capture`, every session
   corruption of rel_harness.BAD_SESSIONS through the analysis and `gonio replay`.

    python bench/soak.py [--runs 200] [--kills 60] [--quick]
"""

from __future__ import annotations

import argparse
import errno
import importlib.util
import platform
import random
import re
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "RELIABILITY.md"
figures = importlib.import_module("figures")  # bench/figures.py (bench/ on sys.path, as for soak_files)


def _harness() -> ModuleType:
    """tests/reliability/rel_harness.py, loaded once (bench/soak_files.py's loader)."""
    return importlib.import_module("soak_files").harness()


h = _harness()
TOL = 0.2


def _unverified(data: Any) -> int:
    """Planned frames missing, plus recorded frames whose TRUE angle (the servo's own position
    during the exposure, meta true_angle_deg) is off the commanded or the measured angle."""
    planned = {(s["step"], s["repeat"]) for s in data.steps}
    got = {f.key for f in data.frames}
    return h.true_angle_report(data, TOL)["off"] + len(planned - got)


# --- 1. soak -------------------------------------------------------------------------------------

def soak_pty(runs: int, work: Path) -> dict[str, Any]:
    """`runs` sweeps through the pty emulator and the real driver, 5 % no reply, 1 % CRC."""
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from sim.config import FaultConfig
    from sim.dxl.pty_server import start_device

    tally: Counter[str] = Counter()
    failures, unverified, wall = [], 0, []
    truth = {"frames": 0, "off": 0, "max_cmd": 0.0, "max_meas": 0.0}
    for run in range(runs):
        faults = FaultConfig(no_reply=0.05, crc_error=0.01, seed=1000 + run)
        with start_device(dynamics="ideal", faults=faults) as dev:
            cfg = h.pty_config(dev.port, seed=run)
            out = work / f"pty{run:03d}"
            t0 = time.perf_counter()
            rig, offset = h.traced_pty_rig(cfg, dev)
            stage = rig.stage
            result = capture(cfg, rig, out)
            wall.append(time.perf_counter() - t0)
            counts = dict(dev.device.faults.counts)
            tally["no-reply"] += counts["no-reply"]
            tally["crc"] += counts["crc"]
            tally["packets"] += dev.device.counts["packets"]
            tally["driver retries"] += stage.retries_done
            tally["resyncs"] += stage.resyncs
            tally["discarded"] += stage.late_replies
            tally["runner retries"] += result.retries
            audit = h.audit_stage(stage, dev, offset)
            tally["accepted"] += audit["accepted"]
            tally["stale accepted"] += audit["stale"]
        data = read_session(out)
        bad = _unverified(data)
        _add_truth(truth, h.true_angle_report(data, TOL))
        unverified += bad
        if result.status != "complete" or bad or audit["stale"]:
            failures.append(f"run {run}: {result.status} ({result.reason}), {bad} unverified, "
                            f"{audit['stale']} stale replies accepted")
        shutil.rmtree(out, ignore_errors=True)
    return {"runs": runs, "failures": failures, "unverified": unverified, "tally": tally, "truth": truth,
            "wall_mean_s": sum(wall) / max(len(wall), 1), "wall_total_s": sum(wall)}


def _add_truth(total: dict[str, Any], one: dict[str, Any]) -> None:
    total["frames"] += one["frames"]
    total["off"] += one["off"]
    total["max_cmd"] = max(total["max_cmd"], one["max_cmd"])
    total["max_meas"] = max(total["max_meas"], one["max_meas"])


def soak_sim(runs: int, work: Path) -> dict[str, Any]:
    """`runs` sweeps on the simulated stage (sim clock), 5 % no reply, 1 % CRC per transaction."""
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from gonio import backends

    tally: Counter[str] = Counter()
    failures, unverified, t0 = [], 0, time.perf_counter()
    truth = {"frames": 0, "off": 0, "max_cmd": 0.0, "max_meas": 0.0}
    for run in range(runs):
        cfg = h.small_config(stage={"faults": {"no_reply": 0.05, "crc_error": 0.01, "seed": run}},
                             scene={**h.SMALL_SCENE, "seed": run})
        out = work / f"sim{run:03d}"
        rig = backends.build_rig(cfg)
        result = capture(cfg, rig, out)
        for k, v in rig.stage.faults.counts.items():
            tally[k] += v
        tally["runner retries"] += result.retries
        data = read_session(out)
        bad = _unverified(data)
        _add_truth(truth, h.true_angle_report(data, TOL))
        unverified += bad
        if result.status != "complete" or bad:
            failures.append(f"run {run}: {result.status} ({result.reason}), {bad} unverified")
        shutil.rmtree(out, ignore_errors=True)
    return {"runs": runs, "failures": failures, "unverified": unverified, "tally": tally, "truth": truth,
            "wall_total_s": time.perf_counter() - t0}


# --- 2. other fault kinds -----------------------------------------------------------------------

def _resume_after(cfg_fault: Any, cfg_clear: Any, out: Path) -> tuple[Any, Any, int]:
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from gonio import backends

    rig = backends.build_rig(cfg_fault)
    first = capture(cfg_fault, rig, out)
    torque_off = not getattr(getattr(rig.stage, "servo", None), "torque", False)
    second = capture(cfg_clear, backends.build_rig(cfg_clear), out, resume=True)
    data = read_session(out)
    ok = second.status == "complete" and not h.check_one_frame_per_step(data) and not _unverified(data)
    return first, torque_off, int(ok)


def fault_kinds(work: Path, n: int) -> list[dict[str, Any]]:
    """Rows: kind, injected, outcome counts."""
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from gonio import backends

    rows: list[dict[str, Any]] = []
    clear = h.small_config()

    # bursts of dropped replies within the retry budget (3 in a row; io_retries 5): survived
    injected = survived = 0
    for run in range(n):
        at = [10 + run, 60 + 2 * run, 110 + 3 * run]
        cfg = h.small_config(stage={"faults": {"drop_burst_at": at, "drop_burst_length": 3}})
        rig = backends.build_rig(cfg)
        res = capture(cfg, rig, work / f"burst{run}")
        injected += rig.stage.faults.counts["burst"]
        survived += rig.stage.faults.counts["burst"] if res.status == "complete" else 0
    rows.append({"kind": "servo: burst of 3 dropped replies", "injected": injected, "survived": survived,
                 "expected": "retried with backoff, sweep completes"})

    # camera faults: re-captured, never recorded
    for kind in ("dropped_frame", "black_frame", "stale_frame"):
        injected = survived = recorded_bad = 0
        for run in range(n):
            cfg = h.small_config(camera={"exposure_s": 0.1, "faults": {kind: 0.1, "seed": run}},
                                 plan={"stop": 60, "capture_retries": 6, "io_retries": 6})
            rig = backends.build_rig(cfg)
            res = capture(cfg, rig, work / f"{kind}{run}")
            log = rig.camera.fault_log
            injected += len(log)
            data = read_session(work / f"{kind}{run}")
            idx = [f.meta["frame_index"] for f in data.frames]
            bad_idx = {i for i, k in log if k != "stale-frame"}
            recorded_bad += len(set(idx) & bad_idx) + (len(idx) - len(set(idx)))
            if res.status == "complete":
                survived += len(log)
        rows.append({"kind": f"camera: {kind.replace('_', ' ')} (10 %)", "injected": injected,
                     "survived": survived, "expected": f"re-captured; recorded as good: {recorded_bad}"})

    # stall, hardware alert, port lost: abort with exit 3, torque off, resume after clearing
    for label, faults in (("burst of 20 dropped replies (beyond the retries)",
                           {"drop_burst_at": [50], "drop_burst_length": 20}),
                          ("stall at 42.5 deg", {"stall_at_deg": 42.5}),
                          ("hardware alert (overload) at 47 deg", {"hardware_alert_at_deg": 47.0}),
                          ("port vanishes after 60 transactions", {"port_lost_after": 60})):
        aborted = off = resumed = 0
        for run in range(n):
            cfg = h.small_config(stage={"faults": faults}, scene={**h.SMALL_SCENE, "seed": run})
            cfg_clear = h.small_config(scene={**h.SMALL_SCENE, "seed": run})
            first, torque_off, ok = _resume_after(cfg, cfg_clear, work / f"abort{len(rows)}-{run}")
            aborted += first.status == "aborted" and first.exit_code == 3 and first.fault_kind is not None
            off += bool(torque_off)
            resumed += ok
        rows.append({"kind": f"servo: {label}", "injected": n, "survived": resumed,
                     "expected": f"aborted exit 3 with the fault named: {aborted}/{n}; torque off: "
                                 f"{off}/{n}; resumed to a complete session: {resumed}/{n}"})
    del clear

    # the pty Dynamixel: alert -> REBOOT -> resume; vanished port -> new port -> resume
    rows.extend(_pty_abort_rows(work, max(2, n // 4)))

    # disk: ENOSPC / EROFS at every raw operation of the writer
    rows.extend(_disk_rows(work))
    return rows


def _pty_abort_rows(work: Path, n: int) -> list[dict[str, Any]]:
    from acquisition.reader import read_session
    from sim.config import FaultConfig
    from sim.dxl.pty_server import start_device

    rows = []
    ok_alert = ok_port = torque_off = torque_kept = 0
    for run in range(n):
        out = work / f"ptyalert{run}"
        with start_device(dynamics="ideal", faults=FaultConfig(hardware_alert_at_deg=32.0 + run)) as dev:
            toml = _pty_toml(work, dev.port, run)
            rc1, _, _ = h.run_cli(["capture", str(toml), "--out", str(out), "--quiet"])
            torque_off += dev.device.get("torque_enable") == 0
            rc2, _, _ = h.run_cli(["check-rig", str(toml), "--reboot", "--no-frame"])
            rc3, _, _ = h.run_cli(["capture", str(toml), "--resume", str(out), "--quiet"])
        ok_alert += (rc1, rc2, rc3) == (3, 0, 0) and not h.check_one_frame_per_step(read_session(out))
        out = work / f"ptyport{run}"
        with start_device(dynamics="ideal", faults=FaultConfig(port_lost_after=60 + 7 * run)) as dev:
            toml = _pty_toml(work, dev.port, run)
            rc1, _, _ = h.run_cli(["capture", str(toml), "--out", str(out), "--quiet"])
            torque_kept += dev.device.get("torque_enable") == 1
        with start_device(dynamics="ideal") as dev:  # plugged in again: a new pty path
            toml = _pty_toml(work, dev.port, run)
            rc2, _, _ = h.run_cli(["capture", str(toml), "--resume", str(out), "--quiet"])
        ok_port += (rc1, rc2) == (3, 0) and not h.check_one_frame_per_step(read_session(out))
    rows.append({"kind": "pty Dynamixel: hardware alert (overload), real driver", "injected": n,
                 "survived": ok_alert,
                 "expected": f"exit 3; the emulator's torque register after the abort: 0 in "
                             f"{torque_off}/{n}; check-rig --reboot clears it, --resume completes"})
    rows.append({"kind": "pty Dynamixel: port vanishes mid-sweep, real driver", "injected": n,
                 "survived": ok_port,
                 "expected": f"exit 3 port-lost; the emulator's torque register after the abort: still 1 in "
                             f"{torque_kept}/{n} (no command can reach a servo whose port is gone); --resume "
                             "on the new port completes"})
    return rows


# --- late replies (issue 12): the pty Dynamixel answers later than stage.timeout_s ------------------

LATE_TIMEOUT_S, LATE_S = 0.05, 0.15


def late_reply_rows(work: Path, n: int) -> list[dict[str, Any]]:
    """Rows: replies later than stage.timeout_s (every one, the first few, single ones, from some
    reply on), through the real driver in a capture; every accepted reply audited, every recorded
    frame's true angle checked, the torque register read after every abort."""
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from sim.dxl.pty_server import ReplyDelay, start_device

    rng = random.Random(12)
    rows = []
    # every reply late: refused at connect (CLI), naming the setting; the torque never came on
    named = torque_off = 0
    late_sent = 0
    for run in range(n):
        with start_device(dynamics="ideal", late=[ReplyDelay(LATE_S)]) as dev:
            toml = _pty_toml(work, dev.port, run, timeout_s=LATE_TIMEOUT_S)
            rc, _, err = h.run_cli(["capture", str(toml), "--out", str(work / f"late-all{run}"), "--quiet"])
            time.sleep(2 * LATE_S)
            named += rc == 3 and "late-reply" in err and f"stage.timeout_s = {LATE_TIMEOUT_S:g} s" in err \
                and "latency timer" in err and "alert" not in err
            torque_off += dev.device.get("torque_enable") == 0
            late_sent += dev.device.counts["late_replies"]
    rows.append({"kind": f"late replies: every reply {LATE_S * 1e3:.0f} ms late (stage.timeout_s = "
                         f"{LATE_TIMEOUT_S * 1e3:.0f} ms), `gonio capture`",
                 "injected": late_sent, "survived": named,
                 "expected": f"exit 3 at connect, one error naming stage.timeout_s and the latency "
                             f"timer, no phantom alert: {named}/{n}; torque register 0: {torque_off}/{n}"})
    scenarios = [
        ("the first 3 replies late", lambda run: [ReplyDelay(LATE_S, first=0, count=3)], "complete"),
        ("3 single replies late at random reply numbers",
         lambda run: [ReplyDelay(LATE_S, first=k, count=1) for k in sorted(rng.sample(range(5, 90), 3))],
         "complete"),
        ("late from a random reply (40..70) on, and staying late",
         lambda run: [ReplyDelay(LATE_S, first=rng.randrange(40, 70))], "aborted"),
    ]
    for label, late_of, want in scenarios:
        ok = stale = accepted = sent = off = frames = torque_zero = 0
        for run in range(n):
            with start_device(dynamics="ideal", late=late_of(run)) as dev:
                cfg = h.pty_config(dev.port, seed=run, timeout_s=LATE_TIMEOUT_S)
                rig, offset = h.traced_pty_rig(cfg, dev)
                stage = rig.stage
                out = work / f"late-{len(rows)}-{run}"
                result = capture(cfg, rig, out)
                time.sleep(2 * LATE_S)  # let every late reply arrive before reading the emulator
                audit = h.audit_stage(stage, dev, offset)
                torque_zero += dev.device.get("torque_enable") == 0
            truth = h.true_angle_report(read_session(out), TOL)
            stale, accepted = stale + audit["stale"], accepted + audit["accepted"]
            sent += audit["late sent"]
            off, frames = off + truth["off"], frames + truth["frames"]
            if want == "complete":
                ok += result.status == "complete" and not truth["off"] and not audit["stale"]
            else:
                ok += (result.status == "aborted" and result.fault_kind == "late-reply"
                       and f"stage.timeout_s = {LATE_TIMEOUT_S:g} s" in result.reason
                       and not truth["off"] and not audit["stale"])
        how = ("sweep completes" if want == "complete" else
               "aborted exit 3 (late-reply, naming stage.timeout_s)")
        rows.append({"kind": f"late replies: {label}", "injected": sent, "survived": ok,
                     "expected": f"{how}: {ok}/{n}; stale replies accepted: {stale} of {accepted} accepted; "
                                 f"frames off their true angle: {off} of {frames}; torque register 0 at the "
                                 f"end: {torque_zero}/{n}"})
    return rows


# Sections that add rows to the table "Faults injected and survived, per kind". Each takes the work
# folder and the runs per fault kind and returns rows {"kind", "injected", "survived", "expected"}.
# bench/soak_files.py (RAW files, disk syscalls, Ctrl-C) appends whole sections of its own (main).
ROW_SECTIONS: list[tuple[str, Callable[[Path, int], list[dict[str, Any]]]]] = [
    ("late replies", late_reply_rows),
]


def _pty_toml(work: Path, port: str, run: int, timeout_s: float = 0.02) -> Path:
    path = work / f"pty-{run}.toml"
    path.write_text(f"""[scene]\nseed = {run}\n[scene.sensor]\nwidth = 64\nheight = 48\n
[stage]\nbackend = "dynamixel"\nport = "{port}"\ntimeout_s = {timeout_s}\nretries = 4
retry_backoff_s = 0.002\n
[camera]\nbackend = "sim"\n[plan]\nsettle_s = 0.0\npoll_s = 0.002\nfsync = false\n""")
    return path


def _disk_rows(work: Path) -> list[dict[str, Any]]:
    from acquisition.capture import capture
    from acquisition.reader import read_session
    from acquisition.session import SessionWriter
    from gonio import backends

    class Disk(SessionWriter):
        at, ops, err = 0, 0, errno.ENOSPC

        def _fail(self) -> None:
            cls = type(self)
            cls.ops += 1
            if cls.ops - 1 >= cls.at:
                raise OSError(cls.err, "injected")

        def _sys_write(self, fd: int, data: bytes) -> None:
            self._fail()
            super()._sys_write(fd, data)

        def _sys_fsync(self, fd: int) -> None:
            self._fail()
            super()._sys_fsync(fd)

        def _sys_rename(self, src: Path, dst: Path) -> None:
            self._fail()
            super()._sys_rename(src, dst)

    cfg = h.small_config(plan={"start": 0, "stop": 40, "step": 10})
    counter = type("C", (Disk,), {"at": 1 << 30, "ops": 0})
    capture(cfg, backends.build_rig(cfg), work / "diskcount", writer_cls=counter)
    total = counter.ops
    rows = []
    for err in (errno.ENOSPC, errno.EROFS):
        clean = resumed = 0
        for at in range(total):
            out = work / f"disk{err}-{at}"
            writer = type("W", (Disk,), {"at": at, "ops": 0, "err": err})
            try:
                capture(cfg, backends.build_rig(cfg), out, writer_cls=writer)
            except OSError as exc:
                ok = exc.errno == err
                if out.exists():
                    data = read_session(out)
                    ok = ok and not data.problems and not list((out / "frames").glob(".*.tmp"))
                    ok = ok and (out / "manifest.jsonl").read_bytes().endswith(b"\n")
                clean += ok
            writer.at = 1 << 30
            res = capture(cfg, backends.build_rig(cfg), out, resume=out.exists())
            resumed += res.status == "complete" and not h.check_one_frame_per_step(read_session(out))
        name = {errno.ENOSPC: "disk full (ENOSPC)", errno.EROFS: "read-only (EROFS)"}[err]
        rows.append({"kind": f"disk: {name} at each of {total} writer operations", "injected": total,
                     "survived": resumed,
                     "expected": f"clean error, valid session, nothing half-written: {clean}/{total}; "
                                 f"resumed: {resumed}/{total}"})
    return rows


# --- 3. kill and resume --------------------------------------------------------------------------

def kills(n: int, work: Path, seed: int = 7) -> dict[str, Any]:
    from acquisition.reader import read_session

    args = h.set_args(h.KILL_OVERRIDES)
    ref_out = work / "kill-reference"
    window = 1.2 * h.reference_run(h.SANDPAPER, ref_out) + 0.02
    ref = read_session(ref_out)
    rng = random.Random(seed)
    planned = len(ref.steps)
    points = [(rng.uniform(0.0, window), None) if i % 2 else (rng.uniform(0.0, 0.004), rng.randrange(planned))
              for i in range(n)]
    outs = [work / f"kill{i:03d}" for i in range(n)]

    def one(i: int) -> Any:
        return h.kill_capture(h.SANDPAPER, outs[i], points[i][0], after_frames=points[i][1])

    with ThreadPoolExecutor(max_workers=2) as pool:
        outcomes = list(pool.map(one, range(n)))
    resumed, identical, problems = 0, 0, []
    frames_at_kill: Counter[int] = Counter()
    for out, k in zip(outs, outcomes, strict=True):
        if k.existed:
            frames_at_kill[k.frames_before if k.status_before == "incomplete" else -1] += 1
            rc, _, err = h.run_cli(["capture", str(h.SANDPAPER), "--resume", str(out), "--quiet", *args])
        else:
            frames_at_kill[-2] += 1
            rc, _, err = h.run_cli(["capture", str(h.SANDPAPER), "--out", str(out), "--quiet", *args])
        data = read_session(out)
        fine = rc == 0 and not h.check_one_frame_per_step(data)
        same = fine and not h.content_diff(ref, data)
        resumed += fine
        identical += same
        if not same:
            diff = h.content_diff(ref, data)[:2]
            problems.append(f"delay {k.delay_s:.3f} s: rc {rc} {err[-200:]!r} {diff}")
        shutil.rmtree(out, ignore_errors=True)
    return {"n": n, "window_s": window, "resumed": resumed, "identical": identical, "problems": problems,
            "frames_at_kill": frames_at_kill, "planned": len(ref.steps)}


# --- 4. bad input ----------------------------------------------------------------------------------

def bad_inputs(work: Path) -> dict[str, Any]:
    configs = {name: h.check_bad_config(work, name) for name in sorted(h.BAD_CONFIGS)}
    base = {False: h.make_session(work / "base-png"), True: h.make_session(work / "base-raw", raw=True)}
    sessions: dict[str, list[str]] = {}
    replays: dict[str, Any] = {}
    (work / "analyze").mkdir()
    (work / "replay").mkdir()
    for name in sorted(h.BAD_SESSIONS):
        raw, corrupt, _, _ = h.BAD_SESSIONS[name]
        sessions[name] = h.check_bad_session(base[raw], work / "analyze", name)
        target = work / "replay" / name
        shutil.copytree(base[raw], target, symlinks=True)
        corrupt(target)
        replayed = work / "replay" / f"{name}-out"
        rc, _, err = h.run_cli(["replay", str(target), "--out", str(replayed), "--quiet"])
        lines = [line for line in err.splitlines() if line.startswith("gonio replay")]
        replays[name] = [] if rc in (0, 2, 3) and len(lines) == 1 and "Traceback" not in err else [
            f"exit {rc}: {err[-200:]!r}"]
        replays[name + " (exit)"] = rc
    return {"configs": configs, "sessions": sessions, "replays": replays}


# --- report ------------------------------------------------------------------------------------------

def render(soak: dict[str, Any], sim: dict[str, Any], rows: list[dict[str, Any]], kill: dict[str, Any],
           bad: dict[str, Any], wall_s: float) -> str:
    t = soak["tally"]
    lines = [
        "# Reliability figures",
        "",
        f"Written by `make soak` (`bench/soak.py`) on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"Python {platform.python_version()}, {platform.machine()}; whole run {wall_s:.0f} s wall.",
        "",
        "## Soak: a sweep repeated with 5 % dropped replies and 1 % CRC errors",
        "",
        "Sweep 0..90 deg in 5 deg steps (19 frames, 64x48 simulated frames). Primary: the Dynamixel "
        "Protocol 2.0 emulator on a pty, driven by the real `rig.dynamixel` driver over the SDK's "
        "PortHandler (wall clock, packet timeout 20 ms, 4 retries with exponential backoff from 2 ms, a "
        "resynchronising READ before each retry); the fault probabilities apply to every status packet, each "
        "run with its own seed. Secondary: the simulated stage (sim clock), faults per stage transaction, "
        "retried by the runner. Unverified = a planned frame missing, or a recorded frame whose true angle "
        "(below) is off its commanded or its measured angle by more than the tolerance (0.2 deg).",
        "",
        "| rig | runs | completed | failures | unverified frames | no reply injected | CRC errors injected "
        "| retries | wall |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| pty Dynamixel + real driver | {soak['runs']} | {soak['runs'] - len(soak['failures'])} | "
        f"{len(soak['failures'])} | {soak['unverified']} | {t['no-reply']} | {t['crc']} | "
        f"{t['driver retries']} (driver) + {t['runner retries']} (runner, incl. re-captures) | "
        f"{soak['wall_total_s']:.0f} s ({soak['wall_mean_s']:.2f} s/run) |",
        f"| simulated stage | {sim['runs']} | {sim['runs'] - len(sim['failures'])} | "
        f"{len(sim['failures'])} | {sim['unverified']} | {sim['tally']['no-reply']} | "
        f"{sim['tally']['crc']} | "
        f"{sim['tally']['runner retries']} (runner) | {sim['wall_total_s']:.0f} s |",
        "",
        f"pty packets exchanged: {t['packets']}; replies the driver accepted: {t['accepted']}, of which "
        f"stale (not the emulator's answer to that very request, audited by `sim.dxl.audit`): "
        f"{t['stale accepted']}; status packets it discarded: {t['discarded']}; resynchronising READs: "
        f"{t['resyncs']}.",
        "",
        "### True positions in the soak",
        "",
        "The simulated camera exposes at the servo's true position: on the pty, the emulator's servo model "
        "(not the Present Position register the driver reads, nor the driver's answer); on the simulated "
        "stage, its `true_angle()`. For every recorded frame both ends of the exposure are compared with "
        "the commanded and the recorded measured angle.",
        "",
        "| rig | frames recorded | frames off (> 0.2 deg) | max true - commanded | max true - measured |",
        "|---|---|---|---|---|",
    ]
    for name, r in (("pty Dynamixel + real driver", soak), ("simulated stage", sim)):
        tr = r["truth"]
        lines.append(f"| {name} | {tr['frames']} | {tr['off']} | {tr['max_cmd']:.4f} deg | "
                     f"{tr['max_meas']:.4f} deg |")
    for f in (soak["failures"] + sim["failures"])[:10]:
        lines.append(f"- failure: {f}")
    lines += [
        "",
        "## Faults injected and survived, per kind",
        "",
        "Survived = the sweep completed (transient faults) or, for faults that must stop the rig, the "
        "session was aborted cleanly and a `--resume` after clearing the fault completed it.",
        "",
        "| fault | injected | survived | expected behaviour and what happened |",
        "|---|---|---|---|",
        f"| servo: no status packet (timeout) | {t['no-reply'] + sim['tally']['no-reply']} | "
        f"{'all' if not soak['failures'] and not sim['failures'] else 'see failures'} | "
        "bounded retries with backoff, sweep completes (soak above) |",
        f"| servo: corrupted status packet (CRC) | {t['crc'] + sim['tally']['crc']} | "
        f"{'all' if not soak['failures'] and not sim['failures'] else 'see failures'} | "
        "bounded retries with backoff, sweep completes (soak above) |",
    ]
    for r in rows:
        lines.append(f"| {r['kind']} | {r['injected']} | {r['survived']} | {r['expected']} |")
    fk = kill["frames_at_kill"]
    mid = sum(v for k, v in fk.items() if k >= 0)
    spread = ", ".join(f"{k}: {v}" for k, v in sorted(fk.items()) if k >= 0)
    lines += [
        "",
        "## Process death: SIGKILL, then --resume",
        "",
        f"`gonio capture` on the sandpaper scene (64x48, seed 11) killed with SIGKILL at {kill['n']} random "
        f"instants: half drawn uniformly from [0, {kill['window_s']:.2f} s] after it printed its session "
        "folder (1.2 x the capture time of an uninterrupted run + 20 ms), half 0-4 ms after a random number "
        "of frame records had appeared in its manifest; then `gonio capture --resume` (or a fresh start "
        "where the kill came before the session existed).",
        "",
        "| kill points | killed mid-sweep | before the session existed | after it completed | resumed to one "
        "verified frame per planned frame | identical to the uninterrupted run |",
        "|---|---|---|---|---|---|",
        f"| {kill['n']} | {mid} | {fk.get(-2, 0)} | {fk.get(-1, 0)} | {kill['resumed']}/{kill['n']} | "
        f"{kill['identical']}/{kill['n']} |",
        "",
        f"Frames already recorded at the kill (of {kill['planned']}): {spread or 'none'}.",
        "Identical = same frame bytes (SHA-256), commanded and measured angles, exposure, gain and meta "
        "(capture counters and times excepted). The dark check is on: a resumed runner reads the level of "
        "the last recorded light frame back from its file, so it makes the same re-capture decisions.",
    ]
    for p in kill["problems"][:10]:
        lines.append(f"- problem: {p}")
    cfg_ok = sum(1 for v in bad["configs"].values() if not v)
    ses_ok = sum(1 for v in bad["sessions"].values() if not v)
    rep = {k: v for k, v in bad["replays"].items() if not k.endswith("(exit)")}
    rep_ok = sum(1 for v in rep.values() if not v)
    exits = Counter(v for k, v in bad["replays"].items() if k.endswith("(exit)"))
    excluded = sum(1 for n in bad["sessions"] if h.BAD_SESSIONS[n][2] == "excluded")
    lines += [
        "",
        "## Bad input",
        "",
        "| input | tried | cleanly refused or excluded | how |",
        "|---|---|---|---|",
        f"| configs through `gonio capture` | {len(bad['configs'])} | {cfg_ok} | exit 2, one line naming "
        "file, key and reason, no session folder, nothing started |",
        f"| sessions through the analysis (`gonio analyze`) | {len(bad['sessions'])} | {ses_ok} | {excluded} "
        f"excluded with the reason in report.json, {len(bad['sessions']) - excluded} refused with one line |",
        f"| the same sessions through `gonio replay` | {len(rep)} | {rep_ok} | one line, exit codes "
        + ", ".join(f"{k}: {v}" for k, v in sorted(exits.items())) + " (0 = the damage did not touch a "
        "served frame) |",
        "",
        "Configs: " + ", ".join(sorted(bad["configs"])) + ".",
        "",
        "Sessions: " + ", ".join(sorted(bad["sessions"])) + ".",
    ]
    for name, problems in [*bad["configs"].items(), *bad["sessions"].items(), *rep.items()]:
        if problems:
            lines.append(f"- NOT clean: {name}: {problems}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    """Run everything and return (and write) the Markdown report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="soak sweeps per rig (default 200)")
    ap.add_argument("--kills", type=int, default=60, help="kill points (default 60)")
    ap.add_argument("--faults", type=int, default=12, help="runs per other fault kind (default 12)")
    ap.add_argument("--quick", action="store_true", help="10 runs, 8 kills, 3 runs per fault kind")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--figures", type=Path, default=ROOT / "bench" / "results",
                    help="folder of the figures JSON soak.json (bench/figures.py)")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.kills, args.faults = 10, 8, 3
    t0 = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="goniorig-soak-"))
    try:
        steps = [
            ("soak (pty)", lambda: soak_pty(args.runs, work)),
            ("soak (sim stage)", lambda: soak_sim(args.runs, work)),
            ("fault kinds", lambda: fault_kinds(work, args.faults)
             + [r for _, section in ROW_SECTIONS for r in section(work, max(2, args.faults // 4))]),
            ("kill and resume", lambda: kills(args.kills, work)),
            ("bad input", lambda: bad_inputs(work)),
        ]
        results = []
        for name, fn in steps:
            t = time.perf_counter()
            results.append(fn())
            print(f"soak: {name}: {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
        text = render(*results, wall_s=time.perf_counter() - t0)
        text += importlib.import_module("soak_files").markdown(work)  # RAW files, disk syscalls, Ctrl-C
    finally:
        shutil.rmtree(work, ignore_errors=True)
    args.out.write_text(text)
    print(f"soak: wrote {args.out}", file=sys.stderr)
    if args.figures is not None:
        size = f"{args.runs} sweeps per rig, {args.kills} kill points, {args.faults} runs per fault kind"
        path = figures.save_figures("soak", f"Reliability soak ({size})", soak_figures(*results, size=size),
                                    args.figures, source=str(args.out.resolve().relative_to(ROOT))
                                    if args.out.resolve().is_relative_to(ROOT)
                                    else f"{args.out} (outside the repository, not committed)")
        print(f"soak: wrote {path}", file=sys.stderr)
    return text


def soak_figures(soak: dict[str, Any], sim: dict[str, Any], rows: list[dict[str, Any]], kill: dict[str, Any],
                 bad: dict[str, Any], size: str) -> list[dict[str, Any]]:
    """The soak's machine-readable figures (bench/figures.py): each a count of cases that went
    right, out of those tried, with the target "all" (met = every one did)."""
    rep = {k: v for k, v in bad["replays"].items() if not k.endswith("(exit)")}
    clean = sum(not v for v in [*bad["configs"].values(), *bad["sessions"].values(), *rep.values()])
    tried = len(bad["configs"]) + len(bad["sessions"]) + len(rep)
    # a kind is survived when every injection was, or (rows counting runs, not injections: late
    # replies) when every "k/n" of its outcome text has k = n
    def _all(r: dict[str, Any]) -> bool:
        parts = [tuple(map(int, m)) for m in re.findall(r"(\d+)/(\d+)", str(r["expected"]))]
        if int(r["survived"]) == int(r["injected"]):
            return all(a == b for a, b in parts)
        return bool(parts) and all(a == b for a, b in parts)

    kinds_ok = sum(_all(r) for r in rows)
    figs = []
    for name, r in (("pty Dynamixel + real driver", soak), ("simulated stage", sim)):
        good = r["runs"] - len(r["failures"])
        figs.append(figures.figure(
            f"soak sweeps completed and verified, {name}", good, f"of {r['runs']}",
            "0..90 deg sweeps with 5 % dropped and 1 % CRC-corrupted status packets that completed with "
            "every frame exposed within 0.2 deg of its commanded and measured angle (true servo position) "
            f"and no stale reply accepted; {size}", "all", good == r["runs"] and r["unverified"] == 0))
    figs += [
        figures.figure("other fault kinds survived every time", kinds_ok, f"of {len(rows)}",
                       "fault kinds of the 'Faults injected and survived, per kind' table (reply bursts, "
                       "camera, stall, alert, vanished port, disk full / read-only, late replies) whose "
                       "every "
                       "injection ended as expected: the sweep completed, or it aborted cleanly (exit 3, "
                       f"torque off where the port is there) and resumed to a complete session; {size}",
                       "all", kinds_ok == len(rows)),
        figures.figure("SIGKILL then --resume identical to an uninterrupted run", kill["identical"],
                       f"of {kill['n']}", "random SIGKILL points of `gonio capture` whose resumed session "
                       "has the same frame bytes, angles, exposure and meta as an uninterrupted run",
                       "all", kill["identical"] == kill["n"]),
        figures.figure("bad inputs cleanly refused or excluded", clean, f"of {tried}",
                       "bad configs (gonio capture) and damaged sessions (gonio analyze, gonio replay) "
                       "refused with one line naming the cause, or excluded with the reason",
                       "all", clean == tried),
    ]
    return figs


if __name__ == "__main__":
    main()
