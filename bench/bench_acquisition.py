"""Benchmark: software overhead of an acquisition on the simulated rig.

On the simulated clock, commanded settle time and exposure cost no wall time, so the wall time of a
capture is all software. It is split by timing every call into the rig and the session writer:

- camera: inside `camera.capture()` (the simulated camera: render, sensor model, PNG encoding);
- stage: inside the stage's methods (the simulated servo; the motor model integrates here);
- writer: inside `SessionWriter.write_frame` and the manifest appends (hashing, files, fsync);
- runner: the rest (move/settle/verify logic, validation of every frame, black-frame check, events).

"Acquisition overhead" = wall - camera: everything acquisition adds to producing the frames.
Baseline measured in the same run: the same 19 x 4 frames rendered by the camera alone at the same
angles, and a naive loop (move, capture, write the file, no checks, no manifest, no fsync).
Target: overhead < 5 ms per angle; the full 19-angle sweep with 4 frames/angle in < 2 s of wall.
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from acquisition.capture import capture  # noqa: E402
from acquisition.session import SessionWriter  # noqa: E402
from gonio import backends  # noqa: E402
from gonio.config import load_config  # noqa: E402

sys.path.insert(0, str(HERE))
from figures import figure, save  # noqa: E402

CONFIG = ROOT / "configs" / "sim-sandpaper.toml"
ANGLES = 19


class Timer:
    def __init__(self):
        self.t = {"camera": 0.0, "stage": 0.0, "writer": 0.0, "camera_cpu": 0.0}

    def wrap(self, obj, names, bucket):
        for name in names:
            fn = getattr(obj, name)

            def timed(*a, _fn=fn, **k):
                t0, c0 = time.perf_counter(), time.thread_time()
                try:
                    return _fn(*a, **k)
                finally:
                    self.t[bucket] += time.perf_counter() - t0
                    if bucket == "camera":
                        self.t["camera_cpu"] += time.thread_time() - c0

            setattr(obj, name, timed)


def _writer_cls(timer):
    class TimedWriter(SessionWriter):
        def write_frame(self, *a, **k):
            t0 = time.perf_counter()
            try:
                return super().write_frame(*a, **k)
            finally:
                timer.t["writer"] += time.perf_counter() - t0

        def event(self, *a, **k):
            t0 = time.perf_counter()
            try:
                return super().event(*a, **k)
            finally:
                timer.t["writer"] += time.perf_counter() - t0

    return TimedWriter


SMALL = ["scene.sensor.width=80", "scene.sensor.height=60", "scene.sensor.supersampling=1",
         "scene.geometry.mm_per_px=1.0"]


def one_capture(dynamics: str, fsync: bool, tmp: Path, extra: tuple[str, ...] = ()) -> dict[str, float]:
    overrides = [f"stage.dynamics='{dynamics}'", "plan.frames_per_angle=4",
                 f"plan.fsync={str(fsync).lower()}"]
    cfg = load_config(CONFIG, [*overrides, *extra])
    rig = backends.build_rig(cfg)
    timer = Timer()
    timer.wrap(rig.camera, ["capture", "flush", "configure"], "camera")
    timer.wrap(rig.stage, ["move_to", "angle", "is_moving", "enable", "max_speed_deg_s", "limits"], "stage")
    out = tmp / f"{dynamics}-{fsync}-{time.perf_counter_ns()}"
    t0, c0 = time.perf_counter(), time.thread_time()
    result = capture(cfg, rig, out, writer_cls=_writer_cls(timer))
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    assert result.status == "complete" and result.frames_written == 76, result
    t = timer.t
    return {"wall": wall, "camera": t["camera"], "stage": t["stage"], "writer": t["writer"],
            "runner": wall - t["camera"] - t["stage"] - t["writer"], "rig_s": result.rig_s,
            "cpu_over": cpu - t["camera_cpu"]}


def baselines(tmp: Path) -> dict[str, float]:
    cfg = load_config(CONFIG, ["plan.frames_per_angle=4"])
    rig = backends.build_rig(cfg)
    rig.stage.enable(True)
    t0 = time.perf_counter()
    for k in range(ANGLES):
        rig.stage.move_to(5.0 * k)
        for _ in range(4):
            rig.camera.capture()
    render = time.perf_counter() - t0
    rig.close()
    rig = backends.build_rig(cfg)
    rig.stage.enable(True)
    folder = tmp / f"naive-{time.perf_counter_ns()}"
    folder.mkdir()
    t0 = time.perf_counter()
    for k in range(ANGLES):
        rig.stage.move_to(5.0 * k)
        rig.clock.sleep(0.2)
        for r in range(4):
            frame = rig.camera.capture()
            (folder / f"{k:03d}_{r}.png").write_bytes(frame.payload)
    naive = time.perf_counter() - t0
    rig.close()
    return {"render": render, "naive": naive}


def _best(runs: list[dict[str, float]]) -> dict[str, float]:
    """The run with the least wall time (least disturbed by other load), as measured."""
    return min(runs, key=lambda r: r["wall"])


def main() -> tuple[str, list[dict]]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-acq-") as d:
        tmp = Path(d)
        one_capture("ideal", True, tmp, tuple(SMALL))  # warm-up: imports, lookup tables
        one_capture("ideal", True, tmp)
        base = baselines(tmp)
        for label, extra, repeats in (("640x480 sandpaper", (), 2), ("80x60", tuple(SMALL), 4)):
            for dynamics in ("ideal", "motor"):
                for fsync in (True, False):
                    runs = [one_capture(dynamics, fsync, tmp, extra) for _ in range(repeats)]
                    rows.append((label, dynamics, fsync, _best(runs), repeats))
    lines = [
        "## Acquisition: software overhead per angle (simulated rig)",
        "",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, "
        f"load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other work shares the "
        "machine: the fastest of the repeats is reported). Input: `configs/sim-sandpaper.toml` "
        "(640x480 png16, sandpaper texture) and the same scene at 80x60 (camera cost negligible, so the "
        "acquisition overhead stands out); 19 angles 0..90 deg, 4 frames per angle = 76 frames; settle "
        "0.2 s and exposure 0.01 s elapse on the simulated clock (zero wall time). Session on the local "
        "ext4 disk (tempdir).",
        "",
        "Pipeline per angle: move -> poll is_moving/angle until settled -> dwell -> verify read-back -> "
        "flush -> 4 x (capture -> validate -> black-frame check -> temp file, fsync, rename -> manifest "
        "line, fsync).",
        "",
        "| frames | stage | fsync | runs | wall (s) | camera (s) | stage (s) | writer (s) | runner (s) | "
        "overhead = wall - camera (ms/angle) | CPU overhead (ms/angle) | simulated time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, dynamics, fsync, m, repeats in rows:
        over = (m["wall"] - m["camera"]) / ANGLES * 1e3
        lines.append(
            f"| {label} | {dynamics} | {'on' if fsync else 'off'} | {repeats} | {m['wall']:.3f} | "
            f"{m['camera']:.3f} | {m['stage']:.3f} | {m['writer']:.3f} | {m['runner']:.3f} | {over:.2f} | "
            f"{m['cpu_over'] / ANGLES * 1e3:.2f} | {m['rig_s']:.2f} |"
        )
    lines += [
        "",
        f"Baselines (same run, 640x480): the camera alone rendering the 76 frames at the 19 angles: "
        f"{base['render']:.3f} s ({base['render'] / ANGLES * 1e3:.1f} ms/angle); a naive loop (move, "
        "capture, write the file; no settle check, no validation, no manifest, no fsync): "
        f"{base['naive']:.3f} s.",
        "",
        "Targets: overhead < 5 ms per angle; full 640x480 sweep < 2 s wall. The camera column is the "
        "simulated camera's own cost (render + sensor model + PNG encoding), which acquisition does not "
        "control; writer = hashing, files, fsync, manifest lines; runner = settle/verify logic, frame "
        "validation, black-frame check, events. CPU overhead = CPU time of the capturing thread minus "
        "the camera's CPU time: the software cost without the time spent waiting for the disk (fsync) "
        "or for a core on a shared machine.",
    ]
    over = [(m["wall"] - m["camera"]) / ANGLES * 1e3 for *_, m, _ in rows]
    cpu = [m["cpu_over"] / ANGLES * 1e3 for *_, m, _ in rows]
    full = [m["wall"] for label, _, _, m, _ in rows if label.startswith("640")]
    figs = [
        figure("software overhead per angle", (min(over), max(over)), "ms",
               "wall time minus the simulated camera's own time, per angle, over the 8 cases of the table "
               "(frame size, servo model, fsync on/off); fastest of the repeats",
               "< 5 ms per angle in every case", max(over) < 5.0),
        figure("CPU overhead per angle", (min(cpu), max(cpu)), "ms",
               "CPU time of the capturing thread minus the camera's, per angle (no disk or core waits)"),
        figure("640x480 sweep, 19 angles x 4 frames", (min(full), max(full)), "s",
               "wall time of the whole simulated capture, most of it the simulated camera",
               "< 2 s", max(full) < 2.0),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("acquisition", result, HERE / "results")
    print(result[0])
