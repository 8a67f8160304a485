"""`gonio sim-dxl [--model xm430-w350|xl430-w250] [--id 1] [--dynamics ideal|motor]`: a virtual servo.

Starts a simulated Dynamixel X-series servo (Protocol 2.0) on a pseudo-terminal, prints the port
path on the first line of output and serves until interrupted (Ctrl-C or SIGTERM: exit 0). Point
the Dynamixel SDK or your own scripts at the printed path as if it were /dev/ttyUSB0.
`--late-ms MS [--late-from N] [--late-count K]` sends replies N .. N+K-1 (0 = the first; all from N
on without --late-count) MS milliseconds late, to try a client against a servo behind a slow adapter.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `sim-dxl` sub-command."""
    p = subparsers.add_parser("sim-dxl", help="serve a simulated Dynamixel on a pty", description=__doc__)
    p.add_argument("--model", choices=("xm430-w350", "xl430-w250"), default="xm430-w350")
    p.add_argument("--id", dest="dxl_id", type=int, default=1, help="Dynamixel ID 0..252 (default 1)")
    p.add_argument("--dynamics", choices=("ideal", "motor"), default="ideal")
    p.add_argument("--baudrate", type=int, default=57600, help="bit/s (default 57600)")
    p.add_argument("--late-ms", type=float, default=0.0, metavar="MS",
                   help="send replies MS milliseconds late (default: none)")
    p.add_argument("--late-from", type=int, default=0, metavar="N",
                   help="first late reply, 0 = the first reply (default 0)")
    p.add_argument("--late-count", type=int, default=None, metavar="K",
                   help="how many replies are late (default: every one from --late-from on)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM; returns 0 on a clean stop, 1 if the pty server failed."""
    import signal
    import sys
    import threading

    from sim.dxl.device import ReplyDelay
    from sim.dxl.pty_server import start_device

    if not 0 <= args.dxl_id <= 252:
        raise ValueError(f"--id {args.dxl_id}: a Dynamixel ID lies in 0..252")
    if not 0.0 <= args.late_ms < 60_000.0 or args.late_from < 0 or (args.late_count or 0) < 0:
        raise ValueError(f"--late-ms {args.late_ms:g} / --late-from {args.late_from} / --late-count "
                         f"{args.late_count}: need 0 <= MS < 60000 and N, K >= 0")
    late = [ReplyDelay(args.late_ms / 1000.0, args.late_from, args.late_count)] if args.late_ms > 0 else []
    handle = start_device(args.model, dxl_id=args.dxl_id, dynamics=args.dynamics, baudrate=args.baudrate,
                          late=late)
    done = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        done.set()

    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(handle.port, flush=True)
        print(f"serving {args.model} id {args.dxl_id} ({args.dynamics} dynamics) at {args.baudrate} bit/s; "
              "Ctrl-C to stop", file=sys.stderr, flush=True)
        while not done.wait(0.2):
            if not handle.alive:
                break
    finally:
        handle.stop()
        for sig, old in previous.items():
            signal.signal(sig, old)
    if handle.error is not None:
        print(f"gonio sim-dxl: server failed: {handle.error}", file=sys.stderr)
        return 1
    return 0
