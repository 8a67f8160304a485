"""The demo's analysis and report writing (issue 10, item 4): what each second of the demo's
analysis is spent on, against the targets.

`gonio demo` (`gonio.commands.demo.run_demo`: `configs/sim-sandpaper.toml`, 640 x 480 png16, 19
angles, the ten models of its [analysis]) runs in a fresh process: the capture, then the analysis
in the same process, as the command does. Beside it, `gonio analyze` of one demo session
(`analyze_session`) in a fresh process (cold: every import paid) and a second run in one process
(warm). The parts are the report's `timings` (wall seconds):

- imports: acquisition.reader, analysis.pipeline (fitting, models, config), analysis.report and
  gonio.config (0 for what the capture already imported);
- read: the session (checksums), its [analysis] config and geometry;
- frames and windows: `analyze()` minus the fits (decode, windows, statistics, normalisation);
- fits: the sum of the fits' own times (`FitResult.seconds`);
- analysis = imports + read + `analyze()` (frames and windows + fits);
- report: report.json and report.html (matplotlib's import and every plot included);
- CPU: CPU seconds of every thread up to the end of `analyze()` and while the report is written.

Targets (issue 10, judged on the demo): the ten fits <= 0.2 s and the whole analysis <= 1 s, so
the analysis without the fits <= 0.8 s. Report writing has no number in the issue ("fast too"): it
is stated, not judged. The machine is shared by several jobs: every wall time is an upper bound.
Run as `python bench/bench_demo.py` (writes bench/results/demo.md and demo.json) or through
bench/run_all.py.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

from figures import figure  # noqa: E402

RUNS = 3

CHILD = r"""
import json, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
mode, path, out = sys.argv[2], Path(sys.argv[3]), Path(sys.argv[4])
if mode == "demo":  # what `gonio demo` runs: capture, then the analysis in the same process
    from gonio.commands.demo import run_demo
    demo = run_demo(path, [], out)
    print(json.dumps({**demo.report.timings, "wall": demo.t_after_capture, "capture": demo.t_capture}))
else:  # `gonio analyze` of the demo session in a fresh process (cold), or its second run (warm)
    from gonio.commands.analyze import analyze_session
    for k in range(2 if mode == "warm" else 1):
        t1 = time.perf_counter()
        report = analyze_session(path, out / f"run{k}")
        wall = time.perf_counter() - t1
    print(json.dumps({**report.timings, "wall": wall}))
"""


def _child(mode: str, path: Path, out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), mode, str(path), str(out)],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _parts(t: dict) -> dict:
    """The table's columns from one run's timings."""
    frames = max(t["analysis"] - t["fits"], 0.0)
    analysis = t["imports"] + t["read"] + t["analysis"]
    return {"imports": t["imports"], "read": t["read"], "frames": frames, "fits": t["fits"],
            "analysis": analysis, "without_fits": analysis - t["fits"], "report": t["report"],
            "wall": t["wall"], "cpu_analysis": t["cpu_analysis"], "cpu_report": t["cpu_report"]}


def _row(label: str, p: dict) -> str:
    return (f"| {label} | {p['imports']:.3f} | {p['read']:.3f} | {p['frames']:.3f} | {p['fits']:.3f} | "
            f"{p['analysis']:.3f} | {p['without_fits']:.3f} | {p['report']:.3f} | {p['wall']:.3f} | "
            f"{p['cpu_analysis']:.2f} / {p['cpu_report']:.2f} |")


def _median(runs: list[dict]) -> dict:
    return {k: statistics.median(p[k] for p in runs) for k in runs[0]}


def main() -> tuple[str, list[dict]]:
    """The Markdown section and its figures (bench/figures.py)."""
    from gonio.backends import capture_config
    from gonio.config import load_config

    config = ROOT / "configs" / "sim-sandpaper.toml"
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as d:
        demos = [_child("demo", config, Path(d) / f"demo{k}") for k in range(RUNS)]
        session = Path(d) / "session"
        capture_config(load_config(config), session)
        cold = [_parts(_child("cold", session, Path(d) / f"cold{k}")) for k in range(RUNS)]
        warm = _parts(_child("warm", session, Path(d) / "warm"))
    demo = [_parts(t) for t in demos]
    med, med_cold = _median(demo), _median(cold)
    load = os.getloadavg()[0]
    cores = len(os.sched_getaffinity(0))
    fits_ok, analysis_ok, without_ok = med["fits"] <= 0.2, med["analysis"] <= 1.0, med["without_fits"] <= 0.8
    capture = statistics.median(t["capture"] for t in demos)
    lines = [
        "## The demo's analysis and report (`bench/bench_demo.py`)",
        "",
        f"Load average at the end {load:.1f} on {cores} cores (a shared machine: every wall time is an upper "
        "bound). The demo (`configs/sim-sandpaper.toml`: 640 x 480 png16, 19 angles, ten models) as `gonio "
        f"demo` runs it (`gonio.commands.demo.run_demo`, {RUNS} fresh processes: capture, median "
        f"{capture:.2f} s, then the analysis in the same process), and `gonio analyze` of one demo session "
        f"(`analyze_session`, {RUNS} fresh processes: cold, every import paid; and a second run in one "
        "process: warm). Wall seconds from the report's `timings`: imports = acquisition.reader, "
        "analysis.pipeline, analysis.report, gonio.config (what the capture has not imported yet); read = "
        "session, checksums, config; frames and windows = `analyze()` minus the fits; analysis = imports + "
        "read + `analyze()`; report = report.json + report.html, matplotlib's import included (started in "
        "a background thread when the command starts: part of it overlaps the capture or the analysis). "
        "CPU = CPU seconds of every thread up to the end of `analyze()` (imports, read, frames, fits) and "
        "while the report is written (a busy machine inflates wall times far more than CPU times).",
        "",
        "| run | imports | read | frames and windows | fits | analysis | analysis without fits | report | "
        "wall (analysis + report) | CPU analysis / report |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_row(f"gonio demo {k + 1}", p) for k, p in enumerate(demo)]
    lines += [_row("gonio demo, median", med)]
    lines += [_row(f"gonio analyze, cold {k + 1}", p) for k, p in enumerate(cold)]
    lines += [_row("gonio analyze, cold, median", med_cold), _row("gonio analyze, warm", warm)]
    lines += [
        "",
        f"Targets (issue 10, the demo, median of {RUNS}): ten fits <= 0.2 s: {med['fits']:.3f} s, "
        f"**{'met' if fits_ok else 'not met'}**; analysis <= 1 s: {med['analysis']:.3f} s, "
        f"**{'met' if analysis_ok else 'not met'}**; the analysis without the fits <= 0.8 s: "
        f"{med['without_fits']:.3f} s, **{'met' if without_ok else 'not met'}**. Report writing: "
        f"{med['report']:.3f} s (no target). A cold `gonio analyze` of the same session pays its imports: "
        f"analysis {med_cold['analysis']:.3f} s, of which imports {med_cold['imports']:.3f} s.",
    ]
    figs = [
        figure("demo: ten fits", med["fits"], "s",
               f"sum of the ten fits' own times in the demo's analyze() (median of {RUNS} `gonio demo` runs)",
               "<= 0.2 s", fits_ok),
        figure("demo: analysis", med["analysis"], "s",
               "the demo's analysis: imports + reading the session + analyze() (frames, windows, "
               f"normalisation, the ten fits), report writing excluded (median of {RUNS} `gonio demo` runs)",
               "<= 1 s", analysis_ok),
        figure("demo: analysis without the fits", med["without_fits"], "s",
               "the demo's analysis minus its fits' times: imports, reading, frames and windows "
               f"(median of {RUNS} `gonio demo` runs)", "<= 0.8 s", without_ok),
        figure("demo: analysis CPU", med["cpu_analysis"], "s",
               "CPU seconds of every thread of the demo's analysis (imports, reading, frames, windows, the "
               f"ten fits; median of {RUNS} `gonio demo` runs): the threads overlap, so an upper bound "
               "on the wall time on an idle machine"),
        figure("demo: report writing", med["report"], "s",
               "write_report of the demo analysis: report.json and report.html with its plots, matplotlib's "
               f"import included (median of {RUNS} `gonio demo` runs)"),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    from figures import save

    result = main()
    save("demo", result, HERE / "results")
    print(result[0])
