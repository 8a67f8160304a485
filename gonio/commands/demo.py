"""`gonio demo [--out DIR] [--config FILE] [--set key=value ...] [--map MODEL [--map-block K]]`:
the whole pipeline on the simulated rig.

Captures `configs/sim-sandpaper.toml` (the seed's sandpaper: fresnel-rough, slope 0.63, n 1.5)
on the simulated stage and camera into DIR/<UTC timestamp>-<config>/, analyses it into that
session's analysis/ folder, and prints the best model, the fitted slope with its 95 % interval
against the ground truth, the path of report.html and how long each stage took. DIR defaults to
demo-output; every run gets a new session folder (sessions are never overwritten).
--map MODEL (vh-rough, corrected-bk; off by default) also fits MODEL at every pixel (or K x K
block) and shows the roughness map in the report, against the single-window fit of the model.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gonio.commands import add_set_option

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-sandpaper.toml"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `demo` sub-command."""
    p = subparsers.add_parser(
        "demo", help="capture the simulated sandpaper, analyse it, write the report", description=__doc__
    )
    p.add_argument("--out", type=Path, help="output folder (default demo-output)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="scene (default sim-sandpaper)")
    add_set_option(p)
    p.add_argument(
        "--map", metavar="MODEL", help="also make a per-pixel roughness map: vh-rough, corrected-bk"
    )
    p.add_argument("--map-block", type=int, default=1, metavar="K", help="map K x K pixel blocks (default 1)")
    p.set_defaults(run=run)


@dataclass
class DemoRun:
    """One demo: the capture's result, the session folder, the report (None when the capture did
    not complete) and the wall seconds of the capture, of the analysis step (analyze_session:
    analysis, report and map; its parts in `report.timings`) and of the whole demo."""

    capture: Any
    session: Path
    report: Any
    t_capture: float
    t_after_capture: float
    t_total: float


def run_demo(
    config: Path, overrides: list[str], out: Path | None, map_model: str | None = None, map_block: int = 1
) -> DemoRun:
    """Capture `config` on the simulated rig into OUT/<UTC stamp>-<config>/ and analyse it (the
    report in its analysis/ folder); what `gonio demo` runs (bench/bench_demo.py times it)."""
    from gonio import backends
    from gonio.commands.analyze import analyze_session, check_map_args, command_tuning
    from gonio.config import load_config

    check_map_args(map_model, map_block)  # before anything is captured
    t0 = time.perf_counter()
    from analysis.report.plots import preload_matplotlib

    preload_matplotlib()  # the report's matplotlib import overlaps the capture
    cfg = load_config(config, overrides)
    if cfg.camera.backend != "sim":
        raise ValueError(f"{config}: gonio demo runs on the simulated camera (camera.backend = 'sim')")
    root = out or Path("demo-output")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    session = root / f"{stamp}-{Path(config).stem}"
    n = 1
    while session.exists():  # a session is never overwritten: a second run gets its own folder
        n += 1
        session = root / f"{stamp}-{Path(config).stem}-{n}"
    result = backends.capture_config(cfg, session)
    t_capture = time.perf_counter() - t0
    if result.status != "complete":
        return DemoRun(result, session, None, t_capture, 0.0, time.perf_counter() - t0)
    t_a0 = time.perf_counter()
    with command_tuning():
        report = analyze_session(session, map_model=map_model, map_block=map_block)
    t_end = time.perf_counter()
    return DemoRun(result, session, report, t_capture, t_end - t_a0, t_end - t0)


def run(args: argparse.Namespace) -> int:
    """Capture, analyse, report."""
    import sys

    from gonio.commands.analyze import interval_text, map_line, slope_line

    demo = run_demo(args.config, args.overrides, args.out, getattr(args, "map", None),
                    getattr(args, "map_block", 1))
    result, report = demo.capture, demo.report
    if report is None:
        print(f"gonio demo: capture {result.status} ({result.reason})", file=sys.stderr)
        return result.exit_code
    print(f"session: {demo.session} ({result.frames_written} frames, captured in {demo.t_capture:.1f} s)")
    print(slope_line(report))
    rows = [(n, f) for n, f in report.fits.items() if f.ok]
    rows.sort(key=lambda nf: nf[1].aic)
    for name, fit in rows:
        p = fit.params.get("slope")
        slope = ""
        if p is not None:
            slope = "slope " + interval_text(p.value, p.ci95)
        print(f"  {name:18s} AIC {fit.aic:12.2f}  {slope}")
    line = map_line(report)
    if line:
        print(line)
    print(f"report: {report.html_path}")
    print(timing_line(report.timings, len(report.fits), demo.t_capture, demo.t_total, demo.t_after_capture))
    return 0


def timing_line(t: dict[str, float], n_fits: int, capture: float, total: float, after_capture: float) -> str:
    """Two lines: 'demo took T s: capture, analysis, report [, map]' and what the analysis covers:
    the imports it needs + reading the session + `analyze()` (frames and windows, normalisation, the
    fits) against its targets (issue 10: analysis <= 1 s, fits <= 0.2 s). The report is writing
    report.json and report.html (matplotlib's import included)."""
    fits = t.get("fits", 0.0)
    frames = max(t.get("analysis", 0.0) - fits, 0.0)
    analysis = t.get("imports", 0.0) + t.get("read", 0.0) + t.get("analysis", 0.0)
    parts = [f"capture {capture:.2f} s", f"analysis {analysis:.2f} s", f"report {t.get('report', 0.0):.2f} s"]
    if "map" in t:
        parts.append(f"map {t['map']:.2f} s")
    rest = after_capture - analysis - t.get("report", 0.0) - t.get("map", 0.0)
    if rest >= 0.05:
        parts.append(f"other {rest:.2f} s")
    head = f"demo took {total:.1f} s: " + ", ".join(parts)
    a_verdict = "<=" if analysis <= 1.0 else "ABOVE"
    f_verdict = "<=" if fits <= 0.2 else "ABOVE"
    return head + (
        f"\n  analysis = imports {t.get('imports', 0.0):.2f} + reading the session {t.get('read', 0.0):.2f}"
        f" + frames and windows {frames:.2f} + {n_fits} fits {fits:.2f} s"
        f" (targets: analysis {a_verdict} 1 s, fits {f_verdict} 0.2 s)"
    )
