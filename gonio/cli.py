"""`gonio`: a thin command line over the Python API.

Each sub-command lives in `gonio/commands/<name>.py` and exposes `register(subparsers)`, which adds
its parser and sets `run`. Command modules import their heavy dependencies inside `run`, so that
`gonio model` never imports OpenCV and a simulated capture never imports a hardware SDK.

Exit codes: 0 success, 1 I/O failure (disk full, read-only target), 2 bad input (config, argument,
session), 3 hardware fault or aborted session, 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

COMMANDS = (
    "model", "check_rig", "capture", "replay", "sim_dxl", "analyze", "fit", "demo", "live", "export",
    "calibrate",
)

EXIT_OK, EXIT_IO, EXIT_INPUT, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered, or only `command` (its module is
    named like it, '-' read as '_') when it is one of them and registers under that name: what
    `main` builds for `gonio COMMAND ...`, ~40 ms of CPU less at every start (the other commands'
    modules, argparse's formatters and gettext look-ups); the whole parser otherwise (help, typos)."""
    module = (command or "").replace("-", "_")
    names = [module] if module in COMMANDS else list(COMMANDS)
    parser = argparse.ArgumentParser(prog="gonio", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in names:
        importlib.import_module(f"gonio.commands.{name}").register(sub)
    if len(names) == 1 and command not in sub.choices:
        return build_parser()
    return parser


def blas_on_calling_thread() -> None:
    """Run OpenBLAS's products on the calling thread (OPENBLAS_NUM_THREADS=1) unless the environment
    says otherwise; effective only before numpy is first imported (a fresh `gonio` process).

    The project's products are small (a fit's Jacobian over ~20 angles; the map's 256-column blocks,
    `analysis.maps.solve_corrected_bk._BLAS_COLS`): OpenBLAS's own thread pool only spins beside the
    analysis' threads. Starting it costs ~0.07 s CPU at numpy's import and ~0.13 s at scipy's, and
    `gonio analyze` at 2 MP ~0.25 s CPU in all (2 cores, measured)."""
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `gonio` console script; returns the process exit code."""
    blas_on_calling_thread()
    from rig.protocols import RigError

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except RigError as exc:
        print(f"gonio {args.command}: hardware fault ({exc.kind}): {exc}", file=sys.stderr)
        return EXIT_FAULT
    except ValueError as exc:
        print(f"gonio {args.command}: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        print(f"gonio {args.command}: {exc}", file=sys.stderr)
        return EXIT_IO
    except KeyboardInterrupt:
        print(f"gonio {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
