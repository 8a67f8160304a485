"""NetCDF (through xarray, h5netcdf engine: NetCDF-4) and CSV exports of a session's curve."""

from __future__ import annotations

import csv
from pathlib import Path

from gonio.export.dataset import COUNT_FIELDS, NUMERIC_FIELDS, ExportInput, load_input, to_dataset

CSV_COLUMNS = ("angle_deg", "measured_deg", *NUMERIC_FIELDS, *COUNT_FIELDS, "valid", "reason")


def _fresh(out: Path) -> Path:
    if out.exists():
        raise ValueError(f"{out}: exists; not overwritten")
    return out.with_name(f".{out.name}.tmp")


def write_netcdf(source: str | Path | ExportInput, out: str | Path, frames: bool = True) -> Path:
    """The dataset of `gonio.export.dataset.to_dataset` (angles as coordinates; the frames too
    when `frames` and the session is found) as a NetCDF-4 file; `out` is never overwritten."""
    data = source if isinstance(source, ExportInput) else load_input(source, frames=frames)
    out = Path(out)
    tmp = _fresh(out)
    ds = to_dataset(data, frames=frames and bool(data.frames))
    encoding = {}
    if "frame_pixels" in ds:
        encoding["frame_pixels"] = {"zlib": True, "complevel": 1, "shuffle": True,
                                    "chunksizes": (1, *ds["frame_pixels"].shape[1:])}
    try:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def write_csv(source: str | Path | ExportInput, out: str | Path) -> Path:
    """One row per commanded angle (CSV_COLUMNS); floats as repr (they read back exactly)."""
    data = source if isinstance(source, ExportInput) else load_input(source, frames=False)
    out = Path(out)
    tmp = _fresh(out)
    cols = data.columns
    try:
        with tmp.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for i in range(cols["angle_deg"].size):
                row = []
                for key in CSV_COLUMNS:
                    v = cols[key][i]
                    row.append(repr(float(v)) if key in ("angle_deg", "measured_deg", *NUMERIC_FIELDS)
                               else str(int(v)) if key in COUNT_FIELDS
                               else ("true" if v else "false") if key == "valid" else str(v))
                w.writerow(row)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
