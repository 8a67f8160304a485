"""`gonio live CONFIG [--host 127.0.0.1] [--port 8765] [--allow-remote] [--set key=value ...]`.

A local web page for aligning the sample before a capture, on a rig of any real or simulated
backend (sim, dynamixel + opencv, raw-folder; a replay rig serves each recorded frame once and is
no live source): the live frame with the detected window, saturation and black-level indicators,
the histogram, the angle, a jog control (go to, step +/-), exposure and gain, and the window
radiance at this angle (`gonio.live`). The first line printed is the URL with this run's access
token. A simulated rig runs on the wall clock here (`[sim] realtime` is forced on): the stage then
moves at its profile velocity as a real one does. Binding to anything but loopback needs
--allow-remote and prints a warning. Ctrl-C stops it with the torque off (exit 130).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, TextIO

from gonio.commands import add_set_option


def register(subparsers: Any) -> None:
    """Add the `live` sub-command."""
    p = subparsers.add_parser(
        "live", help="serve a live alignment page for the rig (frame, window, jog, exposure)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("config", metavar="CONFIG", help="rig configuration (TOML)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0: any free port)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a non-loopback --host (anyone on that network with the URL controls the rig)")
    p.add_argument("--max-fps", type=float, default=10.0, help="frame rate limit (default 10)")
    add_set_option(p)
    p.set_defaults(run=run)


def open_live(cfg: Any) -> Any:
    """A started `gonio.live.rig_loop.LiveRig` on the rig of `cfg` (simulated time switched off)."""
    from gonio.backends import build_rig
    from gonio.live.rig_loop import LiveRig

    if not cfg.sim.realtime:
        cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"realtime": True})})
    rig = build_rig(cfg)
    live = LiveRig(rig, cfg.analysis, {"stage": cfg.stage.backend, "camera": cfg.camera.backend})
    try:
        exposure, gain = getattr(cfg.camera, "exposure_s", None), getattr(cfg.camera, "gain", None)
        if exposure is not None and gain is not None and cfg.camera.backend != "replay":
            rig.camera.configure(float(exposure), float(gain))
        live.start()
    except BaseException:
        live.close()
        raise
    return live


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Serve the page until Ctrl-C; the rig is closed (torque off) on every way out."""
    from gonio.config import load_config
    from gonio.live.server import LiveServer, is_loopback

    out, err = out or sys.stdout, err or sys.stderr
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port {args.port}: not a TCP port (0..65535)")
    if not args.max_fps > 0:
        raise ValueError(f"--max-fps {args.max_fps}: must be positive")
    if not is_loopback(args.host) and not args.allow_remote:
        raise ValueError(
            f"--host {args.host}: not a loopback address; add --allow-remote to serve the rig's "
            "controls to that network"
        )
    cfg = load_config(args.config, args.overrides)
    live = open_live(cfg)
    live.min_period = 1.0 / args.max_fps
    try:
        server = LiveServer(live, args.host, args.port)
        print(server.url, file=out, flush=True)
        if not is_loopback(args.host):
            print(
                f"gonio live: WARNING: listening on {args.host}, not loopback: anyone who can reach "
                "this address and has the URL can move the stage",
                file=err, flush=True,
            )
        simulated = "sim" in (cfg.stage.backend, cfg.camera.backend)
        note = "; simulated rig on the wall clock ([sim] realtime on)" if simulated else ""
        print(f"gonio live: {args.config}: stage {cfg.stage.backend}, camera {cfg.camera.backend}{note}; "
              "Ctrl-C stops (torque off)", file=err, flush=True)
        server.serve()
    finally:
        live.close()
        print("gonio live: stopped; torque off, camera closed", file=err, flush=True)
    return 0
