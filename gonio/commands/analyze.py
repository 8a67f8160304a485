"""`gonio analyze SESSION [--models a,b,...] [--out DIR] [--set analysis.key=value ...] [--map MODEL
[--map-block K] [--scheduler ADDRESS]]`.

Reads the session with `acquisition.reader` (checksums verified; excluded frames become warnings),
takes the `[analysis]` section recorded in the session (overridable with --set and --models),
converts the frames to plain records, runs `analysis.pipeline.analyze` at the session's recorded
[geometry] (co-located when the session has none) and `analysis.report.write_report`: report.json
and report.html into DIR (default SESSION/analysis) and prints the best model, the slope with its
95 % interval and the report's path. Exit 2 for a bad session or argument, 1 for I/O failures.
--map MODEL first fits MODEL at every pixel (analysis.maps: map_*.tif, map_*.png, map_summary.json
in the same folder), optionally per K x K block and on a dask.distributed scheduler, then writes
the report with it: report.json `map` and a "Roughness map" section in report.html comparing the
map's median with the single-window fit of the same model (added to --models when missing).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gonio.commands import add_set_option

SWITCH_INTERVAL_S = 0.0005  # `gonio analyze`'s sys.setswitchinterval (Python's default: 0.005 s)
# OpenCV's own thread pool while `gonio analyze` runs: the frames already stream on one thread per
# stage (analysis.pipeline), so OpenCV's pool only adds its hand-offs and spinning (its kernels on a
# 2 MP frame took ~10 % more CPU on 2 threads than on 1, in no less time, measured)
OPENCV_THREADS = 1
# the cyclic garbage collector's thresholds while `gonio analyze` runs (Python's: 700, 10, 10): the
# command's imports (matplotlib, scipy, pydantic) create ~10^5 objects, which at 700 cost ~250
# collections and ~85 ms of CPU on a 2 MP session, at 20000 ~8 collections and ~40 ms (measured)
GC_THRESHOLD = (20_000, 20, 10)


def opencv_threads(n: int) -> int:
    """Set OpenCV's thread count (cv2.setNumThreads) to n; returns the count it had."""
    import cv2  # frames, windows and thumbnails use it in any case

    previous = int(cv2.getNumThreads())
    cv2.setNumThreads(int(n))
    return previous


@contextlib.contextmanager
def command_tuning() -> Iterator[None]:
    """The process settings an analysis runs under (`gonio analyze`, `gonio demo`, a batch's
    session): a 0.5 ms GIL switch interval, OpenCV on OPENCV_THREADS threads, the collector at
    GC_THRESHOLD; each restored on every exit (an exception, an interrupt included)."""
    # hand the GIL on every 0.5 ms instead of 5 ms: the frames' kernels run in worker threads that
    # release it and need it back between calls, while the background imports (matplotlib, the
    # fitter) hold it for whole switch intervals
    previous = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        cv_threads = opencv_threads(OPENCV_THREADS)
        try:
            thresholds = gc.get_threshold()
            gc.set_threshold(*GC_THRESHOLD)
            try:
                yield
            finally:
                gc.set_threshold(*thresholds)
        finally:
            opencv_threads(cv_threads)
    finally:
        sys.setswitchinterval(previous)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `analyze` sub-command."""
    p = subparsers.add_parser(
        "analyze", help="fit the models to a session and write the report", description=__doc__
    )
    p.add_argument("session", type=Path, nargs="+",
                   help="session folder (holds manifest.jsonl); several: analysed in parallel (gonio.batch)")
    p.add_argument("--models", help="comma-separated model names (default: the session's [analysis].models)")
    p.add_argument("--out", type=Path, help="report folder (default SESSION/analysis)")
    add_set_option(p, "override an analysis key, e.g. analysis.window.margin_px=4; repeatable")
    p.add_argument("--map", metavar="MODEL", help="also fit MODEL at every pixel: vh-rough, corrected-bk")
    p.add_argument("--map-block", type=int, default=1, metavar="K", help="fit K x K pixel blocks (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask.distributed scheduler for --map or several sessions")
    p.set_defaults(run=run)


def analysis_config(recorded: dict[str, Any], overrides: list[str], models: str | None) -> Any:
    """The session's [analysis] section with --set overrides and --models applied, validated."""
    from analysis.config import AnalysisConfig
    from gonio.overrides import ConfigError, apply_overrides

    data = {"analysis": dict(recorded.get("analysis") or {})}
    for text in overrides:
        if not text.split("=", 1)[0].strip().startswith("analysis."):
            raise ConfigError(f"--set {text}: only analysis.* keys can be changed after capture")
    data = apply_overrides(data, overrides)
    if models is not None:
        names = [m.strip() for m in models.split(",") if m.strip()]
        if not names:
            raise ConfigError("--models: no model names given")
        data["analysis"]["models"] = names
    from pydantic import ValidationError

    try:
        cfg = AnalysisConfig.model_validate(data["analysis"])
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        key = ".".join(["analysis", *(str(x) for x in err["loc"])])
        raise ConfigError(f"{key}: {err['msg'].removeprefix('Value error, ')}") from None
    from analysis.models import resolve  # the fitter's model_spec, without importing the fitter

    for name in cfg.models:
        resolve(name)  # unknown names: ValueError before any frame is read
    return cfg


def session_geometry(config: dict[str, Any]) -> tuple[Any, str | None]:
    """The session's `analysis.models.RigGeometry` from its recorded config, and an info line when it
    was not recorded as the top-level [geometry]: a session recorded before that section existed
    keeps its scene.geometry.rig (simulated rigs); one without either reads as co-located."""
    from analysis.models import RigGeometry

    recorded = config.get("geometry")
    if isinstance(recorded, dict) and recorded:
        try:
            return RigGeometry.from_mapping(recorded), None
        except (TypeError, ValueError) as exc:
            raise ValueError(f"session config: geometry: {exc}") from None
    scene = config.get("scene")
    legacy = (scene.get("geometry") or {}) if isinstance(scene, dict) else {}
    if isinstance(legacy, dict) and "rig" in legacy:
        rig = str(legacy["rig"])
        geo = RigGeometry(rig, float(legacy.get("camera_angle_deg", 0.0)) if rig == "bistatic" else 0.0)
        why = f"geometry taken from scene.geometry.rig ({geo.describe()})"
        return geo, f"info: session recorded without [geometry]: {why}"
    return RigGeometry(), "info: session recorded without [geometry]: read as co-located"


def session_info(data: Any) -> dict[str, Any]:
    """The plain session summary the report shows (no acquisition types leak into analysis)."""
    cfg = data.config
    scene = cfg.get("scene") or {}
    summary = {
        "stage": (cfg.get("stage") or {}).get("backend"),
        "camera": (cfg.get("camera") or {}).get("backend"),
        "plan": cfg.get("plan"),
        "material": scene.get("material"),
        "sensor": scene.get("sensor"),
        "texture": scene.get("texture"),
    }
    warnings = [f"session: excluded {p}" for p in data.problems]
    if data.status != "complete":
        warnings.append(f"session status {data.status}: {data.reason}")
    for ev in data.events:
        if ev.get("level") in ("warning", "fault"):
            warnings.append(f"session {ev.get('level')}: {ev.get('kind')}: {ev.get('message')}")
    return {
        "id": data.session_id,
        "path": str(data.path),
        "created": data.start.get("created"),
        "status": data.status,
        "reason": data.reason,
        "software": data.start.get("software") or {},
        "rig": data.start.get("rig") or {},
        "config_summary": {k: v for k, v in summary.items() if v is not None},
        "warnings": warnings,
        "frames": [
            {"angle_deg": f.angle_deg, "measured_deg": f.measured_deg, "kind": f.kind} for f in data.frames
        ],
    }


def frame_records(data: Any) -> list[Any]:
    """The reader's verified frames as analysis.frames.FrameRecord."""
    from analysis.frames import FrameRecord

    return [FrameRecord.from_mapping({**f.record, "path": str(f.path)}) for f in data.frames]


def check_map_args(model: str | None, block: int = 1) -> None:
    """Bad --map / --map-block: ValueError before any frame is read (or captured)."""
    if not model:
        return
    from analysis.maps.design import map_models, map_solver

    if map_solver(model) is None:
        choices = ", ".join(map_models())
        raise ValueError(f"--map: model {model!r} has no per-pixel solver (choose from {choices})")
    if block < 1:
        raise ValueError(f"--map-block {block}: must be >= 1")


def _with_map_model(cfg: Any, model: str) -> tuple[Any, str | None]:
    """cfg with the map's model among the fitted ones (the map is compared with its single-window
    fit); the info line saying so, or None when it was already requested."""
    from analysis.models import resolve  # the fitter's canonical_name, without importing the fitter

    if resolve(model).name in {resolve(m).name for m in cfg.models}:
        return cfg, None
    note = f"info: {model} added to the fitted models to compare the roughness map with its window fit"
    return cfg.model_copy(update={"models": [*cfg.models, model]}), note


def analyze_session(
    session: Path,
    out: Path | None = None,
    models: str | None = None,
    overrides: list[str] | None = None,
    html: bool = True,
    map_model: str | None = None,
    map_block: int = 1,
    scheduler: str | None = None,
) -> Any:
    """Read, analyse and write the report of one session; returns the analysis.report.Report.

    map_model: also fit this model at every pixel (K x K block: map_block) on `scheduler` (None:
    local threads): the frames are decoded first, then the map is fitted in a background thread
    beside the window analysis; the map files go into the report folder and the map into the
    report (report.json `map`, the "Roughness map" section of report.html). A map that cannot be
    made (e.g. no sample found) leaves a report whose `map` holds the reason, then raises
    ValueError; any other error of the map (an OSError: an unreachable dask scheduler, a failed
    write) is raised once the window analysis has ended, with no report written. When the window
    analysis fails (an error, Ctrl-C), the map is stopped and waited for (about one strip of its
    fit) and writes no file after the failure.

    The report's `timings` (wall seconds): imports (the analysis' modules, 0 once imported; the
    session is read in a thread meanwhile), read (what is left of reading the session and its
    checksums, and the config), map (decoding the frames, then fitting the map in a background
    thread, which runs beside the analysis), analysis (`analyze()`: frames, windows, normalisation
    and the fits), fits (their sum, inside analysis) and report (report.json and report.html,
    matplotlib's import included); cpu_analysis and cpu_report: CPU seconds of every thread up to the
    end of `analyze()` and while the report is written (the background matplotlib import is counted
    where it runs)."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    from concurrent.futures import ThreadPoolExecutor, wait

    from acquisition.reader import read_session

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="read-session") as pool:
        # the session is read (checksums: hashlib releases the GIL) while the analysis' modules are
        # imported; a bad --map is still reported first
        reading = pool.submit(read_session, session)
        from analysis.pipeline import analyze
        from analysis.report import write_report
        from gonio.overrides import apply_overrides  # noqa: F401 (analysis_config's: timed as an import)

        timings = {"imports": time.perf_counter() - t0}
        t0 = time.perf_counter()
        if html:  # matplotlib's import overlaps reading and measuring the frames
            from analysis.report.plots import preload_matplotlib

            preload_matplotlib()
        check_map_args(map_model, map_block)
        data = reading.result()
    cfg = analysis_config(data.config, list(overrides or []), models)
    if not data.frames:
        raise ValueError(f"{session}: the session holds no readable frames")
    out_dir = out if out is not None else Path(session) / "analysis"
    info = session_info(data)
    if html:  # the angle plot's data is the session's: drawn while the frames are analysed
        from analysis.report.plots import angle_plot_ahead, stage_angles

        angle_plot_ahead(*stage_angles(info["frames"]))
    geometry, note = session_geometry(data.config)
    if note:
        info["warnings"] = [*info["warnings"], note]
    records = frame_records(data)
    roughness_map: dict[str, Any] | None = None
    failure: ValueError | None = None
    decoded: dict[str, Any] = {}  # the map's decoded frames, which the window analysis reuses
    timings["read"] = time.perf_counter() - t0
    pending: Any = None  # the map, fitted in a background thread beside the window analysis
    figures: Any = None  # the report's window-analysis figures, drawn while the map is fitted
    map_done: list[float] = []
    stop = threading.Event()  # set when this command fails: the background map then ends
    if map_model:
        from analysis.maps.session import start_map_records

        cfg, note = _with_map_model(cfg, map_model)
        if note:
            info["warnings"] = [*info["warnings"], note]
        try:  # decodes the frames (into `decoded`) here, then fits in the background
            pending = start_map_records(
                records, cfg, map_model, map_block, scheduler, Path(out_dir), geometry, decoded, stop
            )
            pending.add_done_callback(lambda _: map_done.append(time.perf_counter()))
        except ValueError as exc:
            failure = exc
            roughness_map = {"model": map_model, "error": str(exc)}
    t1 = time.perf_counter()
    try:
        result = analyze(
            records,
            cfg,
            info,
            data.ground_truth,
            geometry=geometry,
            roughness_map=roughness_map,
            decoded=decoded,
        )
    except BaseException:  # an error or Ctrl-C: the map stops within a strip, writes nothing more
        if pending is not None:
            stop.set()
            wait([pending])
        raise
    timings["analysis"] = time.perf_counter() - t1
    if pending is not None:
        if html:  # the figures of the window analysis are drawn while the map is fitted
            from analysis.report.html import draw_figures_ahead

            figures = draw_figures_ahead(result)
        try:
            res = pending.result()
            roughness_map = {"summary": res.summary, "files": res.files}
        except ValueError as exc:
            failure = exc
            roughness_map = {"model": map_model, "error": str(exc)}
        result = dataclasses.replace(result, roughness_map=roughness_map)
    if map_model:  # decoding the frames, then the fit beside the window analysis
        timings["map"] = (map_done[0] if map_done else time.perf_counter()) - t0 - timings["read"]
    timings["fits"] = sum(f.seconds for f in result.fits.values())
    t0, cpu1 = time.perf_counter(), time.process_time()
    report = write_report(result, out_dir, html=html, figures=figures)
    timings["report"] = time.perf_counter() - t0
    timings["cpu_analysis"] = cpu1 - cpu0
    timings["cpu_report"] = time.process_time() - cpu1
    report.timings = timings
    if failure is not None:
        raise ValueError(f"--map {map_model}: {failure}") from failure
    return report


def map_line(report: Any) -> str | None:
    """'map MODEL: WxH px, slope median ..., IQR ...; window fit ...: PATH' (None without a map)."""
    m = report.data.get("map")
    if not m or m.get("error"):
        return None
    s = m.get("slope") or {}
    text = f"median {s['median']:.4g}, IQR {s['iqr']:.3g}" if s.get("count") else "no pixel fitted"
    c = (m.get("comparison") or {}).get("slope") or {}
    if c.get("window_value") is not None:
        verdict = {True: "agrees", False: "DISAGREES", None: "no uncertainty"}[c.get("agree")]
        text += f" (window fit {c['window_value']:.4g}: {verdict})"
    shape = m.get("shape") or [0, 0]
    png = Path(report.json_path).parent / m["files"]["slope_png"] if report.json_path else None
    valid = 100 * (m.get("valid_fraction") or 0.0)
    return f"map {m['model']}: {shape[1]}x{shape[0]} px, valid {valid:.1f} %, slope {text}: {png}"


def interval_text(value: float, ci: Any, brackets: str = "[]", sep: str = ", ") -> str:
    """value and its 95 % interval with enough significant digits to resolve the interval (at
    least 4): '0.63022 [0.63004, 0.63038]', never an interval that rounds onto the truth."""
    import math

    digits = 4
    if ci is not None:
        width = abs(float(ci[1]) - float(ci[0]))
        scale = max(abs(float(value)), abs(float(ci[0])), abs(float(ci[1])))
        if width > 0 and scale > 0 and math.isfinite(width) and math.isfinite(scale):
            digits = max(4, min(12, int(math.ceil(math.log10(scale / width))) + 2))
    v = f"{value:.{digits}g}"
    if ci is None:
        return f"{v} {brackets[0]}–{brackets[1]}"
    return f"{v} {brackets[0]}{ci[0]:.{digits}g}{sep}{ci[1]:.{digits}g}{brackets[1]}"


def slope_line(report: Any) -> str:
    """'best model X; slope m [lo, hi] (truth t)' for the terminal."""
    best = report.best_model
    if best is None:  # say why: every invalid angle with its reason (also in report.json)
        why = [f"{m.angle_deg:g} deg: {m.reason}" for m in report.measurements if not m.valid]
        return "no model could be fitted" + (f" ({'; '.join(why)})" if why else "")
    fit = report.fits[best]
    text = f"best model (AIC): {best}"
    p = fit.params.get("slope")
    if p is not None:
        if p.ci95:
            text += "; slope m = " + interval_text(p.value, p.ci95, "()", " .. ").replace("(", "(95 % CI ", 1)
        else:
            text += f"; slope m = {p.value:.4g} (no interval)"
    gt = report.data.get("ground_truth") or {}
    truth = (gt.get("truth") or {}).get("slope")
    if truth is not None:
        inside = p is not None and p.ci95 is not None and p.ci95[0] <= truth <= p.ci95[1]
        text += f"; ground truth {truth:.4g} ({'inside' if inside else 'OUTSIDE'} the interval)"
    return text


def session_task(session: str, out: str, models: str | None, overrides: list[str]) -> dict[str, Any]:
    """One session of a batch (gonio.batch): analyse it, write its report into `out`, return
    {"data": the report document, "html": None}."""
    with command_tuning():
        report = analyze_session(Path(session), Path(out), models, list(overrides))
    return {"data": report.data, "html": None}


def run(args: argparse.Namespace) -> int:
    """Analyse SESSION and print the summary (several sessions: gonio.batch)."""
    if len(args.session) > 1:
        from gonio.batch import analyze_sessions_command

        return analyze_sessions_command(args, session_task)
    args.session = args.session[0]
    with command_tuning():
        report = analyze_session(
            args.session,
            args.out,
            args.models,
            args.overrides,
            map_model=getattr(args, "map", None),
            map_block=getattr(args, "map_block", 1),
            scheduler=getattr(args, "scheduler", None),
        )
    for warning in report.warnings:  # a damaged frame is left out, never silently
        if warning.startswith("frame excluded: "):
            print(f"warning: {warning}", file=sys.stderr)
    print(slope_line(report))
    for name, fit in report.fits.items():
        p = fit.params.get("slope")
        if p is not None and name != report.best_model:
            ci = interval_text(p.value, p.ci95) if p.ci95 else f"{p.value:.4g} [no interval]"
            print(f"  {name}: slope {ci}, AIC {fit.aic:.2f}")
    line = map_line(report)
    if line:
        print(line)
    print(f"report: {report.html_path}")
    return 0
