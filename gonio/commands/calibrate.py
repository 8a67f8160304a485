"""`gonio calibrate response CONFIG [--out FILE] [--method robertson|debevec] [--exposures N]
[--stops LO HI] [--angle DEG]` and `gonio calibrate flat CONFIG [--out FILE] [--frames N]`.

response: on the rig CONFIG builds (the simulated one by default), turns the sample to --angle
(default plan.start), captures an exposure bracket of N frames at base * 2**s for N stops s evenly
spaced in [LO, HI] (base = camera.exposure_s), recovers the inverse response per channel with
OpenCV (analysis.radiometry.response) and writes the response file (JSON: curve, uncertainty,
method, exposures, camera identity). Use it with `--set analysis.response='"file:FILE"'` or
`[analysis] response = "file:FILE"`.

flat: puts the uniform target in view (a camera with `set_target`, e.g. the simulator's
`scene.reference`; otherwise whatever is in front of the camera: a diffuser, or the light alone),
captures N frames (and as many dark frames when the camera can switch the light), linearises
them with the config's `[analysis] response`, averages and normalises them
(analysis.radiometry.flat) and writes the flat-field NPZ. Use it with `[analysis] flat = "file:FILE"`.

A calibration file is never overwritten. Exit codes: 0 ok, 2 bad input, 1 I/O failure, 3 fault.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from gonio.commands import add_set_option

DEFAULT_STOPS = (-10.0, 3.0)
DEFAULT_EXPOSURES = 53
FLAT_SATURATION = 0.001  # largest saturated fraction of a flat frame


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `calibrate` sub-command and its `response` and `flat` actions."""
    p = subparsers.add_parser(
        "calibrate", help="recover the camera response or record a flat field", description=__doc__
    )
    sub = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    r = sub.add_parser("response", help="exposure bracket -> inverse response file (JSON)")
    r.add_argument("config", help="rig/scene TOML file")
    add_set_option(r)
    r.add_argument("--out", type=Path, help="response file (default calibration/response-<config>.json)")
    r.add_argument("--method", choices=("robertson", "debevec"), default="robertson")
    r.add_argument("--exposures", type=int, default=DEFAULT_EXPOSURES, help="frames in the bracket")
    r.add_argument(
        "--stops",
        type=float,
        nargs=2,
        default=DEFAULT_STOPS,
        metavar=("LO", "HI"),
        help="bracket range in stops around camera.exposure_s (default -10 3)",
    )
    r.add_argument("--angle", type=float, help="sample angle (deg, default plan.start)")
    r.add_argument("--subsets", type=int, default=8, help="pixel subsets for the uncertainty (default 8)")
    r.set_defaults(run=run_response)
    f = sub.add_parser("flat", help="uniform target -> flat-field file (NPZ)")
    f.add_argument("config", help="rig/scene TOML file")
    add_set_option(f)
    f.add_argument("--out", type=Path, help="flat-field file (default calibration/flat-<config>.npz)")
    f.add_argument("--frames", type=int, default=16, help="frames averaged (default 16)")
    f.set_defaults(run=run_flat)


def _settle(rig: Any, angle: float, tolerance: float = 0.2) -> float:
    """Move to `angle` (deg) and wait until the stage is settled there; the read-back angle."""
    from rig.protocols import RigError

    stage, clock = rig.stage, rig.clock
    here = float(stage.angle())
    stage.move_to(angle)
    timeout = 2.0 * abs(angle - here) / max(float(stage.max_speed_deg_s()), 1e-6) + 2.0
    deadline = clock.now() + timeout
    while True:
        pos = float(stage.angle())
        if not stage.is_moving() and abs(pos - angle) <= tolerance:
            return pos
        if clock.now() >= deadline:
            raise RigError(f"stage did not settle at {angle:g} deg (read back {pos:.3f})", kind="stall")
        clock.sleep(0.01)


def _camera_setting(cfg: Any) -> tuple[float, float]:
    exposure = getattr(cfg.camera, "exposure_s", None)
    gain = getattr(cfg.camera, "gain", 1.0)
    if not isinstance(exposure, int | float) or exposure <= 0:
        raise ValueError(f"camera.backend = {cfg.camera.backend!r}: no camera.exposure_s to bracket around")
    return float(exposure), float(gain)


def capture_bracket(rig: Any, angle: float, exposures: list[float], gain: float) -> tuple[list[Any], float]:
    """Frames of the static scene at `angle` (deg), one per exposure (s); (frames, read-back angle)."""
    rig.stage.enable(True)
    measured = _settle(rig, angle)
    frames = []
    for t in exposures:
        rig.camera.configure(t, gain)
        rig.camera.flush()
        frames.append(rig.camera.capture())
    return frames, measured


def calibrate_response(
    cfg: Any,
    out: Path,
    method: str = "robertson",
    n_exposures: int = DEFAULT_EXPOSURES,
    stops: tuple[float, float] = DEFAULT_STOPS,
    angle: float | None = None,
    subsets: int = 8,
) -> dict[str, Any]:
    """Capture a bracket on cfg's rig, recover the response, write `out`; a summary dict."""
    import numpy as np

    from analysis.radiometry.response import recover_response, write_response
    from gonio import backends

    if n_exposures < 2:
        raise ValueError(f"--exposures {n_exposures}: need at least 2")
    lo, hi = float(stops[0]), float(stops[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"--stops {lo:g} {hi:g}: need LO < HI")
    if Path(out).exists():
        raise ValueError(f"{out}: already exists; a calibration file is never overwritten")
    base, gain = _camera_setting(cfg)
    exposures = [base * 2.0**s for s in np.linspace(lo, hi, n_exposures)]
    target = cfg.plan.start if angle is None else float(angle)
    t0 = time.perf_counter()
    rig = backends.build_rig(cfg)
    try:
        frames, measured = capture_bracket(rig, target, exposures, gain)
        identity = rig.camera.identity()
    finally:
        rig.close()
    t_capture = time.perf_counter() - t0
    fmt = frames[0].meta.get("pixel_format")
    if fmt != "srgb8" or frames[0].pixels.dtype != np.uint8:
        raise ValueError(
            f"camera delivers {fmt!r} frames: response recovery is for 8-bit encoded (srgb8) cameras; "
            "linear16 and RAW frames are linear already"
        )
    used = [float(f.meta.get("exposure_s", t)) for f, t in zip(frames, exposures, strict=True)]
    curve = recover_response([f.pixels for f in frames], used, method, subsets)
    curve.camera = dict(identity)
    curve.capture = {
        "angle_deg": target,
        "measured_deg": measured,
        "gain": gain,
        "stops": [lo, hi],
        "frames": len(frames),
        "subsets": subsets,
    }
    sha = write_response(Path(out), curve)
    lo_c, hi_c = curve.valid_codes
    rel = curve.uncertainty[lo_c : hi_c + 1] / np.maximum(curve.linear[lo_c : hi_c + 1], 1e-30)
    return {
        "path": str(out),
        "sha256": sha,
        "valid_codes": [lo_c, hi_c],
        "median_rel_uncertainty": float(np.median(rel)),
        "coverage": curve.coverage,
        "capture_s": t_capture,
        "total_s": time.perf_counter() - t0,
    }


def calibrate_flat(cfg: Any, out: Path, n_frames: int = 16) -> dict[str, Any]:
    """Capture the uniform target on cfg's rig, average, normalise, write `out`; a summary dict."""
    import numpy as np

    from analysis.frames import linearise_pixels
    from analysis.radiometry.flat import make_flat, write_flat
    from gonio import backends

    if n_frames < 2:
        raise ValueError(f"--frames {n_frames}: need at least 2")
    if Path(out).exists():
        raise ValueError(f"{out}: already exists; a calibration file is never overwritten")
    a = cfg.analysis
    t0 = time.perf_counter()
    rig = backends.build_rig(cfg)
    cam = rig.camera
    set_target = getattr(cam, "set_target", None)
    set_light = getattr(cam, "set_light", None)
    try:
        if callable(set_target):
            set_target("flat")
        cam.flush()
        lights = [cam.capture() for _ in range(n_frames)]
        darks = []
        if callable(set_light):
            set_light(False)
            cam.flush()
            darks = [cam.capture() for _ in range(n_frames)]
            set_light(True)
        identity = cam.identity()
    finally:
        rig.close()

    def rate(frame: Any) -> np.ndarray:
        if frame.meta.get("pixel_format") == "raw":
            raise ValueError("flat field from RAW frames is not supported (use a PNG/TIFF output)")
        signal, sat, _ = linearise_pixels(
            frame.pixels, frame.meta, a.response, a.gamma, a.response_lut, "flat frame"
        )
        if float(np.mean(sat)) > FLAT_SATURATION:
            raise ValueError(
                f"flat field: {100 * float(np.mean(sat)):.1f} % of a frame's pixels are saturated; "
                "lower camera.exposure_s (or the light) and record it again"
            )
        return signal / np.float32(
            float(frame.meta.get("exposure_s", 1.0)) * float(frame.meta.get("gain", 1.0))
        )

    dark = np.mean([rate(d) for d in darks], axis=0) if darks else None
    rates = [rate(f) - dark if dark is not None else rate(f) for f in lights]
    meta = {
        "frames": n_frames,
        "dark_frames": len(darks),
        "response": a.response,
        "camera": identity,
        "target": "flat" if callable(set_target) else "as in view",
        "exposure_s": float(lights[0].meta.get("exposure_s", 0.0)),
    }
    flat = make_flat(rates, meta)
    sha = write_flat(Path(out), flat)
    return {
        "path": str(out),
        "sha256": sha,
        "min": float(flat.flat.min()),
        "max": float(flat.flat.max()),
        "median_stderr": float(np.median(flat.stderr)),
        "total_s": time.perf_counter() - t0,
    }


def _default(config: str, kind: str, suffix: str) -> Path:
    return Path("calibration") / f"{kind}-{Path(config).stem}{suffix}"


def run_response(args: argparse.Namespace) -> int:
    """`gonio calibrate response`."""
    from gonio.config import load_config

    cfg = load_config(args.config, args.overrides)
    out = args.out or _default(args.config, "response", ".json")
    s = calibrate_response(cfg, out, args.method, args.exposures, tuple(args.stops), args.angle, args.subsets)
    print(s["path"])
    from analysis.radiometry.response import FULL_COVERAGE

    if s["coverage"] is not None and s["coverage"] < FULL_COVERAGE:
        print(
            f"gonio calibrate response: warning: the exposure ladder samples the levels unevenly (coverage "
            f"{s['coverage']:.2f} < {FULL_COVERAGE}); the curve may ripple beyond its stated uncertainty: "
            "use more exposures (a smaller stop spacing)",
            file=sys.stderr,
        )
    print(
        f"gonio calibrate response: valid codes {s['valid_codes'][0]}..{s['valid_codes'][1]}, "
        f"median relative uncertainty {100 * s['median_rel_uncertainty']:.2f} %, "
        f"sha256 {s['sha256'][:12]}; {s['total_s']:.1f} s"
    )
    return 0


def run_flat(args: argparse.Namespace) -> int:
    """`gonio calibrate flat`."""
    from gonio.config import load_config

    cfg = load_config(args.config, args.overrides)
    out = args.out or _default(args.config, "flat", ".npz")
    s = calibrate_flat(cfg, out, args.frames)
    print(s["path"])
    print(
        f"gonio calibrate flat: flat {s['min']:.4f}..{s['max']:.4f}, median per-pixel error "
        f"{100 * s['median_stderr']:.3f} %, sha256 {s['sha256'][:12]}; {s['total_s']:.1f} s"
    )
    return 0
