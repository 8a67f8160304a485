"""`gonio export SESSION --to nexus|netcdf|csv [--out FILE] [--no-frames]`: a session in a lab format.

Reads the session's report (`SESSION/analysis/report.json`, from `gonio analyze`) for the per-angle
radiance, its standard error and the fits, and the session itself (checksums verified) for the
frames and the resolved config; SESSION may also be a report folder or a report.json. Writes
NeXus/HDF5 (h5py), NetCDF-4 (xarray, angles as coordinates) or CSV (the curve). The default FILE
is SESSION/analysis/export.{nxs,nc,csv}; an existing file is never overwritten (exit 2). Prints
the path written, its size and the time taken.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO

SUFFIXES = {"nexus": ".nxs", "netcdf": ".nc", "csv": ".csv"}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `export` sub-command."""
    p = subparsers.add_parser(
        "export", help="write a session as NeXus/HDF5, NetCDF or CSV", description=__doc__
    )
    p.add_argument("session", type=Path, help="session folder (with analysis/report.json), or a report")
    p.add_argument("--to", required=True, choices=sorted(SUFFIXES), help="output format")
    p.add_argument("--out", type=Path, help="output file (default SESSION/analysis/export.EXT)")
    p.add_argument("--no-frames", action="store_true", help="leave the image stack out (nexus, netcdf)")
    p.set_defaults(run=run)


def default_out(source: Path, fmt: str) -> Path:
    """SESSION/analysis/export.EXT, or beside the report for a report folder or file."""
    folder = source.parent if source.is_file() else source
    if (folder / "manifest.jsonl").is_file():
        folder = folder / "analysis"
    return folder / f"export{SUFFIXES[fmt]}"


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Export args.session to args.to; returns 0 (ValueError: bad input, exit 2)."""
    import time

    from gonio.export import load_input, write_csv, write_netcdf, write_nexus

    out = out or sys.stdout
    target = args.out or default_out(args.session, args.to)
    if target.exists():
        raise ValueError(f"{target}: exists; not overwritten (choose another --out)")
    frames = not args.no_frames and args.to != "csv"
    t0 = time.perf_counter()
    data = load_input(args.session, frames=frames)
    if args.to == "nexus":
        write_nexus(data, target, frames=frames)
    elif args.to == "netcdf":
        write_netcdf(data, target, frames=frames)
    else:
        write_csv(data, target)
    seconds = time.perf_counter() - t0
    n_frames = len(data.frames) if frames else 0
    size = target.stat().st_size
    shown = f"{size / 1e6:.2f} MB" if size >= 1e6 else f"{size / 1e3:.1f} kB"
    print(
        f"{target}  ({shown}, {data.columns['angle_deg'].size} angles, "
        f"{n_frames} frames, {seconds:.2f} s)",
        file=out,
    )
    return 0
