"""Read a CSV table of bidirectional measurements from any instrument.

Format: a header row names the columns (case and surrounding spaces ignored); lines that are empty
or start with '#' are skipped. Angles in degrees. Geometry, one of two forms:

- `theta_i, theta_r, phi_r`: the models' convention (incident azimuth at 180 deg, so back-scatter
  is phi_r = 180);
- `theta_i, phi_i, theta_v, phi_v`: the lab convention, the azimuths of the light and camera
  directions, both pointing away from the surface, in one frame; converted with
  phi_r = 180 + phi_v - phi_i (then reduced to [0, 360)), theta_r = theta_v.

Value: a column `radiance`, or `brdf` (sr^-1), which is multiplied by cos theta_i (radiance =
BRDF * E0 cos theta_i with E0 in the free scale); exactly one of the two. An optional `stderr`
column in the units of the value column is used as given (scaled by cos theta_i with `brdf`).
Other columns are ignored (listed in `source["ignored_columns"]`).

A malformed row (wrong number of fields, a field that is not a finite number, a polar angle
outside [0, 90] deg, a stderr that is not positive) refuses the whole file: ValueError
"FILE: line L (data row R): reason". A well-formed measurement whose value is not positive is kept
out of the fit and listed in `excluded` with its reason (a real instrument's dark or
background-subtracted reading; the relative error model needs a positive level).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from analysis.tables.data import Excluded, Table

MODEL_GEOMETRY = ("theta_i", "theta_r", "phi_r")
LAB_GEOMETRY = ("theta_i", "phi_i", "theta_v", "phi_v")
VALUE_COLUMNS = ("radiance", "brdf")


def lab_to_model_azimuth(phi_i_deg: np.ndarray | float, phi_v_deg: np.ndarray | float) -> np.ndarray:
    """phi_r = 180 + phi_v - phi_i (deg), reduced to [0, 360): the models' reflected azimuth from
    the lab azimuths of the light and camera directions (module docstring)."""
    return np.mod(180.0 + np.asarray(phi_v_deg, dtype=float) - np.asarray(phi_i_deg, dtype=float), 360.0)


def _columns(path: Path, header: list[str]) -> tuple[dict[str, int], str, str, list[str]]:
    names = [h.strip().lower() for h in header]
    index: dict[str, int] = {}
    for k, nm in enumerate(names):
        if not nm:
            continue
        if nm in index:
            raise ValueError(f"{path}: line 1: column {nm!r} appears twice")
        index[nm] = k
    model = all(c in index for c in MODEL_GEOMETRY)
    lab = all(c in index for c in LAB_GEOMETRY)
    if model and lab:
        raise ValueError(
            f"{path}: line 1: both geometry forms present ({', '.join(MODEL_GEOMETRY)} and "
            f"{', '.join(LAB_GEOMETRY)}); give one"
        )
    if not (model or lab):
        raise ValueError(
            f"{path}: line 1: no geometry: need columns {', '.join(MODEL_GEOMETRY)} or "
            f"{', '.join(LAB_GEOMETRY)} (degrees); found {', '.join(n for n in names if n) or 'none'}"
        )
    values = [c for c in VALUE_COLUMNS if c in index]
    if len(values) != 1:
        why = "both" if values else "neither"
        raise ValueError(f"{path}: line 1: need exactly one value column, radiance or brdf ({why} found)")
    used = set(MODEL_GEOMETRY if model else LAB_GEOMETRY) | {values[0], "stderr"}
    ignored = [n for n in names if n and n not in used]
    return index, ("model" if model else "lab"), values[0], ignored


def _number(path: Path, line: int, row: int, name: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(
            f"{path}: line {line} (data row {row}): {name} = {text.strip()!r} is not a number"
        ) from None
    if not math.isfinite(v):
        raise ValueError(f"{path}: line {line} (data row {row}): {name} = {text.strip()!r} is not finite")
    return v


def read_csv_table(path: Path | str, name: str | None = None) -> Table:
    """The measurements of a CSV file (module docstring); ValueError naming the file, line and
    reason for anything malformed, OSError if it cannot be read."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8-sig") as fh:
        lines = [(k, ln) for k, ln in enumerate(fh.read().splitlines(), start=1)]
    body = [(k, ln) for k, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not body:
        raise ValueError(f"{path}: empty file: need a header row and at least one data row")
    (_, htext), data = body[0], body[1:]
    header = next(csv.reader([htext]))
    index, form, value_col, ignored = _columns(path, header)
    has_se = "stderr" in index
    ti, tr, pr, val, se, rows = [], [], [], [], [], []
    excluded: list[Excluded] = []
    for row, (line, text) in enumerate(data, start=1):
        fields = next(csv.reader([text]))
        if len(fields) != len(header):
            raise ValueError(
                f"{path}: line {line} (data row {row}): {len(fields)} fields, the header has {len(header)}"
            )
        get = {c: fields[k] for c, k in index.items()}
        wanted = (MODEL_GEOMETRY if form == "model" else LAB_GEOMETRY) + (value_col,)
        v = {c: _number(path, line, row, c, get[c]) for c in wanted}
        polar = ("theta_i", "theta_r") if form == "model" else ("theta_i", "theta_v")
        for c in polar:
            if not 0.0 <= v[c] <= 90.0:
                raise ValueError(
                    f"{path}: line {line} (data row {row}): {c} = {v[c]:g} deg is outside [0, 90]"
                )
        s = None
        if has_se:
            s = _number(path, line, row, "stderr", get["stderr"])
            if s <= 0.0:
                raise ValueError(f"{path}: line {line} (data row {row}): stderr = {s:g} must be positive")
        if form == "model":
            t_r, p_r = v["theta_r"], float(np.mod(v["phi_r"], 360.0))
        else:
            t_r, p_r = v["theta_v"], float(lab_to_model_azimuth(v["phi_i"], v["phi_v"]))
        cos_i = math.cos(math.radians(v["theta_i"])) if value_col == "brdf" else 1.0
        y = v[value_col] * cos_i
        if not y > 0.0:
            why = (
                f"{value_col} = {v[value_col]:g} is not positive"
                if v[value_col] <= 0
                else (f"brdf * cos theta_i = {y:g} at theta_i = {v['theta_i']:g} deg is not positive")
            )
            excluded.append(Excluded(row, why))
            continue
        ti.append(v["theta_i"])
        tr.append(t_r)
        pr.append(p_r)
        val.append(y)
        se.append(None if s is None else s * cos_i)
        rows.append(row)
    if not val:
        raise ValueError(f"{path}: no measurement with a positive value (of {len(data)} data rows)")
    value_text = (
        "radiance" if value_col == "radiance" else "brdf x cos(theta_i) (radiance up to the free scale)"
    )
    return Table(
        name=name or path.stem,
        theta_i=np.array(ti),
        theta_r=np.array(tr),
        phi_r=np.array(pr),
        value=np.array(val),
        stderr=np.array(se, dtype=float) if has_se else None,
        rows=np.array(rows, dtype=np.int64),
        excluded=excluded,
        source={
            "format": "csv",
            "path": str(path),
            "geometry_columns": "theta_i, theta_r, phi_r"
            if form == "model"
            else "theta_i, phi_i, theta_v, phi_v (phi_r = 180 + phi_v - phi_i)",
            "value": value_text,
            "stderr": "given (stderr column)" if has_se else "none: error model estimated from the residuals",
            "ignored_columns": ignored,
            "data_rows": len(data),
        },
    )
