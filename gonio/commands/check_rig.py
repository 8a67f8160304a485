"""`gonio check-rig CONFIG [--set key=value ...] [--move DEG]`: check the real hardware of a config.

Connects the stage (ping, model number and name, firmware, operating mode, Hardware Error Status,
limits written), prints the present angle and the link's counts (retries, late status packets
discarded), takes one test frame and prints its statistics. `--reboot` reboots a servo that reports a
hardware alert (as `stage.reboot_on_alert = true` does at every connect). Nothing
moves unless `--move DEG` asks; then the stage moves there, waits until it is settled (not moving and
within plan.tolerance_deg, timeout from distance and profile velocity) and prints the read-back angle.
A settle failure is RigError(kind="stall") (exit 3).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, TextIO

from gonio.commands import add_set_option


def register(subparsers: Any) -> None:
    """Add the `check-rig` sub-command."""
    p = subparsers.add_parser(
        "check-rig",
        help="connect to the rig's servo and camera, print what they report; move only with --move",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("config", metavar="CONFIG", help="rig configuration (TOML)")
    add_set_option(p)
    p.add_argument(
        "--move",
        type=float,
        default=None,
        metavar="DEG",
        help="move the sample to DEG degrees, verify and print the read-back angle",
    )
    p.add_argument(
        "--reboot",
        action="store_true",
        help="reboot the servo first if it reports a hardware alert (clears the alert)",
    )
    p.add_argument("--no-frame", action="store_true", help="do not take a test frame")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Check the rig described by args.config; returns 0, raises RigError on a hardware fault."""
    from gonio.config import load_config
    from rig.clock import WallClock

    out = out or sys.stdout
    cfg = load_config(args.config, args.overrides)
    clock = WallClock()
    print(f"config: {args.config}", file=out)
    stage = camera = None
    try:
        stage = _stage(cfg, clock, args.reboot, out)
        if stage is not None and args.move is not None:
            _move(stage, args.move, cfg.plan.tolerance_deg, clock, out)
        elif args.move is not None:
            raise ValueError(f"--move: stage backend {cfg.stage.backend!r} is not a real stage")
        if not args.no_frame:
            camera = _camera(cfg, clock, out)
            if camera is not None:
                _test_frame(camera, out)
    finally:
        if stage is not None:
            stage.close()
        if camera is not None:
            camera.close()
    print("check-rig: ok", file=out)
    return 0


def _stage(cfg: Any, clock: Any, reboot: bool, out: TextIO) -> Any:
    sc = cfg.stage
    if sc.backend != "dynamixel":
        print(f"stage: backend {sc.backend!r} (not hardware; nothing to check)", file=out)
        return None
    from rig.dynamixel import DynamixelStage

    print(f"stage: dynamixel ID {sc.id} on {sc.port} at {sc.baudrate} baud (protocol 2.0)", file=out)
    stage = DynamixelStage(sc, clock, reboot_on_alert=reboot)
    ident = stage.identity()
    lo_p, hi_p = stage.position_limits_pulses()
    latency = ident["latency_timer_ms"]
    mode = {3: "position", 4: "extended position"}.get(ident["operating_mode"], "?")
    lines = [
        f"ping: ok, model number {ident['model_number']} ({ident['model_name']}), "
        f"firmware {ident['firmware']}",
        f"operating mode: {ident['operating_mode']} ({mode})",
        f"hardware error status: 0x{stage.hardware_error_status():02x}",
        f"limits: {sc.min_deg:.3f} .. {sc.max_deg:.3f} deg (Min/Max Position Limit {lo_p} .. {hi_p} pulses)",
        f"profile velocity: {stage.max_speed_deg_s():.2f} deg/s",
        f"present angle: {stage.angle():.3f} deg",
    ]
    if latency is not None:
        hint = "" if latency <= 1 else "  (set it to 1 ms: see README, 'Real hardware')"
        lines.append(f"FTDI latency timer: {latency} ms{hint}")
    link = stage.link_counts()
    late = link["late_replies"]
    lines.append(
        f"link: {link['transactions']} transactions, {link['retries']} retries, {late} late or foreign "
        f"status packets discarded (never read as data)"
        + (f"  (replies come later than stage.timeout_s = {sc.timeout_s:g} s: raise it, or set the "
           "adapter's latency timer to 1 ms)" if late else "")
    )
    for line in lines:
        print(f"  {line}", file=out)
    return stage


def _move(stage: Any, target: float, tolerance: float, clock: Any, out: TextIO) -> None:
    from rig.protocols import RigError

    start = stage.angle()
    stage.move_to(target)  # refuses a target outside the limits (RigError out-of-range)
    timeout = 2.0 * abs(target - start) / stage.max_speed_deg_s() + 2.0
    t0 = clock.now()
    while True:
        moving = stage.is_moving()
        angle = stage.angle()
        if not moving and abs(angle - target) <= tolerance:
            break
        if clock.now() - t0 > timeout:
            stage.enable(False)
            raise RigError(
                f"stage: not settled at {target} deg within {timeout:.1f} s (at {angle:.3f} deg, "
                f"moving={moving}); torque switched off",
                kind="stall",
            )
        clock.sleep(0.01)
    print(
        f"  move: {start:.3f} -> {target:.3f} deg, read back {angle:.3f} deg "
        f"(error {angle - target:+.3f} deg, settled in {clock.now() - t0:.2f} s)",
        file=out,
    )


def _camera(cfg: Any, clock: Any, out: TextIO) -> Any:
    cc = cfg.camera
    if cc.backend == "opencv":
        from rig.opencv_camera import OpenCVCamera

        print(f"camera: opencv device {cc.device!r}", file=out)
        return OpenCVCamera(cc)
    if cc.backend == "raw-folder":
        from rig.raw_folder import RawFolderCamera

        how = f"trigger {cc.trigger_command!r}" if cc.trigger_command else "no trigger: take a picture now"
        print(
            f"camera: raw-folder {cc.folder} ({cc.pattern}); {how}; waiting up to {cc.timeout_s} s", file=out
        )
        return RawFolderCamera(cc, clock)
    print(f"camera: backend {cc.backend!r} (not hardware; nothing to check)", file=out)
    return None


def _test_frame(camera: Any, out: TextIO) -> None:
    import numpy as np

    ident = camera.identity()
    if ident.get("backend") == "opencv":
        refused = ", ".join(ident.get("refused") or []) or "none"
        print(
            f"  opened: api {ident.get('api')}, {ident.get('width')}x{ident.get('height')}, "
            f"settings refused by the driver: {refused}",
            file=out,
        )
    camera.flush()
    frame = camera.capture()
    px = frame.pixels
    meta = frame.meta
    white = float(meta.get("white_level") or np.iinfo(px.dtype).max)
    sat = float(np.count_nonzero(px >= white)) / px.size
    shape = "x".join(str(s) for s in px.shape)
    print(
        f"  test frame: {shape} {px.dtype} {meta.get('pixel_format')}, {len(frame.payload)} bytes "
        f"{frame.suffix}",
        file=out,
    )
    print(
        f"  pixels: min {int(px.min())} max {int(px.max())} mean {float(px.mean()):.2f} "
        f"std {float(px.std()):.2f}, saturated {100 * sat:.3f}% (white level {white:g})",
        file=out,
    )
    if meta.get("pixel_format") == "raw":
        print(
            f"  raw: CFA {meta.get('cfa_pattern')}, black levels {meta.get('black_level')}, "
            f"file {meta.get('source_file')}",
            file=out,
        )
    print(f"  exposure {meta.get('exposure_s')} s, gain {meta.get('gain')}", file=out)
