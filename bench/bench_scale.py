"""Analysis at camera resolution: how `gonio analyze` grows with the frame size.

For each frame size a simulated sandpaper session (`configs/sim-sandpaper.toml`, the sample 40 mm
wide filling ~70 % of the frame width, mm_per_px scaled) is captured once, then, each step in a
fresh process (so that its peak resident memory is its own):

- decode: `analysis.frames.load_frame` of every frame (file -> linear radiance), the yardstick;
- analyze: `gonio analyze SESSION --models corrected-bk` (detection, window statistics, fit,
  report.json and report.html);
- map: `gonio analyze SESSION --models corrected-bk --map corrected-bk` (n free; detection,
  registration, noise model, per-pixel fit, map files, report).

Peak RSS = the child's VmHWM (/proc/self/status: its own address space's peak; ru_maxrss, the
fallback elsewhere, keeps the forking parent's peak across exec, so a bench run after another one in
the same run_all process read the earlier bench's 1.9 GiB at every size); CPU = the child's user +
system seconds over every thread
(a loaded machine inflates wall times more than CPU times; the targets are on wall time).
The project's modules are compiled to bytecode first
(`compileall`, into the git-ignored __pycache__ folders), as an installed package's are: with
PYTHONDONTWRITEBYTECODE set (this machine's shells) every child would otherwise compile ~60 modules
from source (~0.25 s CPU per command). 24 MP uses fewer angles (said in the table) to keep the run
short; its RAW (DNG) frames are decoded without demosaicing. Targets (issue 13, at 2 MP x 19
angles): analyze <= 3x decode, map <= 6x decode. The machine is shared: timings are upper bounds.
The 2 MP row, which carries the targets, is measured in ROUNDS rounds (decode, analyze, map in turn
each round): its ratios are the median of the rounds' own ratios (each step over the decode of its
round), its times the rounds' medians, and every round's ratios are listed under the table (one
run moved by up to ~1.3x between runs on this shared machine: 5.0-6.9x in four runs of the map).
Run as `python bench/bench_scale.py` (writes bench/results/scale.md and scale.json) or through
bench/run_all.py; `python bench/bench_scale.py 0.3 2` runs only those sizes and only prints.
"""

from __future__ import annotations

import compileall
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402

# (label, width, height, output, angle step in deg)
SIZES = [
    ("0.3 MP", 640, 480, "png16", 5.0),
    ("2 MP", 1632, 1224, "png16", 5.0),
    ("8 MP", 3264, 2448, "tiff16", 10.0),
    ("24 MP RAW", 6000, 4000, "dng", 15.0),
]

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
step, session, out = sys.argv[2], Path(sys.argv[3]), Path(sys.argv[4])
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
t0, c0 = time.perf_counter(), cpu()
if step == "decode":
    from acquisition.reader import read_session
    from gonio.commands.analyze import analysis_config, frame_records
    from analysis.frames import load_frame
    data = read_session(session)
    recs = frame_records(data)
    cfg = analysis_config(data.config, [], None)
    t0, c0 = time.perf_counter(), cpu()
    for r in recs:
        load_frame(r, cfg.response, cfg.gamma, cfg.response_lut)
    extra = {"frames": len(recs)}
else:
    from gonio.cli import main
    args = ["analyze", str(session), "--models", "corrected-bk", "--out", str(out)]
    if step == "map":
        args += ["--map", "corrected-bk"]
    assert main(args) == 0
    extra = {}
    if step == "map":
        extra = json.loads((out / "map_summary.json").read_text())["timings"]
def peak_mib():
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"seconds": time.perf_counter() - t0, "cpu_s": cpu() - c0, "rss_mib": peak_mib(), **extra}))
"""


def _capture(width: int, height: int, output: str, step: float, out: Path) -> None:
    from gonio.backends import capture_config
    from gonio.config import load_config

    mm = 40.0 / (0.7 * width)
    cfg = load_config(ROOT / "configs" / "sim-sandpaper.toml", [
        f"scene.sensor.width={width}", f"scene.sensor.height={height}", f"scene.geometry.mm_per_px={mm:.6g}",
        f'scene.sensor.output="{output}"', f"plan.step={step}", "plan.stop=90.0",
    ])
    result = capture_config(cfg, out)
    assert result.status == "complete", result.reason


def _child(step: str, session: Path, out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), step, str(session), str(out)],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


ROUNDS = 3  # rounds of the 2 MP row (module docstring)


def _median_step(runs: list[dict]) -> dict:
    """The median run of `runs` by wall time (an odd count; its own CPU, RSS and stage times)."""
    return sorted(runs, key=lambda r: r["seconds"])[len(runs) // 2]


def main(labels: list[str] | None = None) -> tuple[str, list[dict]]:
    """The table (and figures) for every size, or only those whose label's first word is one of
    `labels` (e.g. ["0.3", "2"] while iterating: the label's first word)."""
    rows, figs = [], []
    for pkg in ("rig", "sim", "acquisition", "analysis", "gonio"):
        compileall.compile_dir(ROOT / pkg, quiet=1)
    sizes = [s for s in SIZES if not labels or s[0].split()[0] in labels]
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as d:
        for label, w, h, output, step in sizes:
            session = Path(d) / label.replace(" ", "_")
            t0 = time.perf_counter()
            _capture(w, h, output, step, session)
            cap = time.perf_counter() - t0
            rounds = []
            for _ in range(ROUNDS if label == "2 MP" else 1):
                dec = _child("decode", session, Path(d) / "none")
                one = _child("analyze", session, Path(d) / f"{label}-one")
                mp = _child("map", session, Path(d) / f"{label}-map")
                shutil.rmtree(Path(d) / f"{label}-one")
                shutil.rmtree(Path(d) / f"{label}-map")
                rounds.append((dec, one, mp))
            dec, one, mp = (_median_step([r[k] for r in rounds]) for k in range(3))
            ratios = [(o["seconds"] / de["seconds"], m["seconds"] / de["seconds"]) for de, o, m in rounds]
            rx = (statistics.median(r[0] for r in ratios), statistics.median(r[1] for r in ratios))
            rows.append((label, w, h, output, dec["frames"], cap, dec, one, mp, rx, ratios))
            for p in session.glob("frames/*"):
                p.unlink()  # free the disk before the next size
    lines = [
        "## Analysis at camera resolution (`bench/bench_scale.py`)",
        "",
        f"Load average at the end {os.getloadavg()[0]:.1f} on {len(os.sched_getaffinity(0))} cores (the "
        "machine is shared: every time is an upper bound). Simulated sandpaper sessions, corrected-bk "
        "(n free); each step in its own process. x decode = the step's wall time over decoding the "
        "frames. CPU = user + system seconds of every thread of the step (2 cores: a step whose "
        "threads overlap can take less wall time than CPU time). With --map the map runs on "
        "background threads beside the window analysis: its stage times overlap the rest of the "
        "command and do not add up to its wall time.",
        "",
        "| frames | format | angles | decode [s] | analyze [s] (x decode) | map [s] (x decode) | "
        "map: register / noise / fit / calibrate / write [s] | CPU decode / analyze / map [s] | "
        "peak RSS decode / analyze / map [MiB] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    notes = []
    for label, w, h, output, nf, _cap, dec, one, mp, rx, ratios in rows:
        ds = dec["seconds"]
        if len(ratios) > 1:
            each = ", ".join(f"{a:.1f}x / {b:.1f}x" for a, b in ratios)
            notes.append(f"{label}: {len(ratios)} rounds, times and ratios are medians (module docstring); "
                         f"each round's analyze / map over its decode: {each}.")
        lines.append(
            f"| {label} ({w}x{h}) | {output} | {nf} | {ds:.2f} | {one['seconds']:.2f} "
            f"({rx[0]:.1f}x) | {mp['seconds']:.2f} ({rx[1]:.1f}x) | "
            f"{mp.get('register_s', 0):.2f} / {mp.get('noise_s', 0):.2f} / {mp.get('fit_s', 0):.2f} / "
            f"{mp.get('calibrate_s', 0):.2f} / "
            f"{mp.get('write_s', 0):.2f} | {dec['cpu_s']:.2f} / {one['cpu_s']:.2f} / {mp['cpu_s']:.2f} | "
            f"{dec['rss_mib']:.0f} / {one['rss_mib']:.0f} / "
            f"{mp['rss_mib']:.0f} |"
        )
        if label == "2 MP":
            per = f" (median of {len(ratios)} rounds' ratios)" if len(ratios) > 1 else ""
            figs.append(figure("gonio analyze, 2 MP x 19 angles", rx[0], "x decode",
                               "wall time of `gonio analyze --models corrected-bk` (report included) over "
                               f"the time to decode the 19 frames{per}", "<= 3x", rx[0] <= 3.0))
            figs.append(figure("gonio analyze --map corrected-bk, 2 MP x 19 angles", rx[1],
                               "x decode", "wall time with the n-free per-pixel map (detection and "
                               f"registration included) over the decode time{per}", "<= 6x",
                               rx[1] <= 6.0))
        if label.startswith("24"):
            figs.append(figure("peak memory of the map at 24 MP", mp["rss_mib"] / 1024, "GiB",
                               f"peak RSS of `gonio analyze --map corrected-bk` on {nf} RAW 6000x4000 frames",
                               "< 24 GiB", mp["rss_mib"] / 1024 < 24.0))
    if notes:
        lines += ["", *notes]
    return "\n".join(lines), figs


if __name__ == "__main__":
    some = sys.argv[1:]  # size labels: a partial run prints its rows and keeps bench/results/scale.*
    result = main(some or None)
    if not some:
        save("scale", result, HERE / "results")
    print(result[0])
