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
from pathlib import Path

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


def run(args: argparse.Namespace) -> int:
    """Capture, analyse, report."""
    import sys

    from gonio import backends
    from gonio.commands.analyze import analyze_session, check_map_args, interval_text, map_line, slope_line
    from gonio.config import load_config

    map_model = getattr(args, "map", None)
    map_block = getattr(args, "map_block", 1)
    check_map_args(map_model, map_block)  # before anything is captured
    t0 = time.perf_counter()
    cfg = load_config(args.config, args.overrides)
    if cfg.camera.backend != "sim":
        raise ValueError(f"{args.config}: gonio demo runs on the simulated camera (camera.backend = 'sim')")
    root = args.out or Path("demo-output")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    session = root / f"{stamp}-{Path(args.config).stem}"
    n = 1
    while session.exists():  # a session is never overwritten: a second run gets its own folder
        n += 1
        session = root / f"{stamp}-{Path(args.config).stem}-{n}"
    result = backends.capture_config(cfg, session)
    t_capture = time.perf_counter() - t0
    if result.status != "complete":
        print(f"gonio demo: capture {result.status} ({result.reason})", file=sys.stderr)
        return result.exit_code
    t_a0 = time.perf_counter()
    report = analyze_session(session, map_model=map_model, map_block=map_block)
    t_total = time.perf_counter() - t0
    t_analysis = time.perf_counter() - t_a0
    print(f"session: {session} ({result.frames_written} frames, captured in {t_capture:.1f} s)")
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
    m = report.data.get("map") or {}
    t_map = sum(float(v) for v in (m.get("timings") or {}).values() if v is not None)
    extra = f", map {t_map:.1f} s" if m and not m.get("error") else ""
    t_fits = sum(f.seconds for f in report.fits.values())
    print(
        f"demo took {t_total:.1f} s (capture {t_capture:.1f} s, analysis {t_analysis:.1f} s"
        f" of which {len(report.fits)} fits {t_fits:.2f} s{extra})"
    )
    return 0
