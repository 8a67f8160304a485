"""Read the CUReT BRDF measurement database (Dana, van Ginneken, Nayar, Koenderink, ACM TOG 18(1),
1999): `abrdf.dat` (one line per sample: the sample number, then 205 BRDF values in sr^-1,
averaged over R, G, B) with `table.txt` (one line per measurement: its index, then theta_v, phi_v,
theta_i, phi_i in radians; the lab convention, both directions pointing away from the surface).

Conversion to the models' geometry (degrees): theta_r = theta_v, phi_r = 180 + phi_v - phi_i
(reduced to [0, 360)); the value fitted is radiance = BRDF * cos theta_i (E0 in the free scale).

Excluded measurements, each with its reason in `Table.excluded` (the row is the measurement index
1..205 of table.txt):
- a BRDF that is not positive (the database has a few negative values, e.g. sample 4: -0.009);
- saturation: CUReT publishes the fraction of pixels above 240 per measurement in `rover.dat`,
  `gover.dat`, `bover.dat` (same layout as abrdf.dat, in percent). When these files lie beside
  abrdf.dat (or one is given), a measurement whose largest channel overflow exceeds
  `overflow_limit` percent is excluded as "overflow". Without them the saturation cannot be
  checked from abrdf.dat alone, and `source["overflow"]` says so (a report warning).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from analysis.tables.csv_table import lab_to_model_azimuth
from analysis.tables.curet_names import CURET_NAMES
from analysis.tables.data import Excluded, Table

OVERFLOW_FILES = ("rover.dat", "gover.dat", "bover.dat")
OVERFLOW_LIMIT_PERCENT = 1.0  # default: more than 1 % of the pixels above 240 is "overflow"
N_MEASUREMENTS = 205


def _numbers(path: Path, what: str) -> list[tuple[int, list[float]]]:
    """(line number, numbers) of every non-empty line; ValueError naming the file and line."""
    out = []
    with open(path, encoding="utf-8") as fh:
        for line, text in enumerate(fh, start=1):
            if not text.strip():
                continue
            try:
                vals = [float(x) for x in text.split()]
            except ValueError:
                bad = next(x for x in text.split() if not _is_float(x))
                raise ValueError(f"{path}: line {line}: {bad!r} is not a number ({what})") from None
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"{path}: line {line}: a value is not finite ({what})")
            out.append((line, vals))
    if not out:
        raise ValueError(f"{path}: empty file ({what})")
    return out


def _is_float(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


def read_geometry(path: Path | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta_i, theta_r, phi_r) in degrees, models' convention, of the measurements in a CUReT
    `table.txt` (index, theta_v, phi_v, theta_i, phi_i in radians), ordered by index 1..N."""
    path = Path(path)
    rows = _numbers(path, "CUReT geometry table: index theta_v phi_v theta_i phi_i in radians")
    idx, geo = [], []
    for line, vals in rows:
        if len(vals) != 5:
            raise ValueError(f"{path}: line {line}: {len(vals)} fields, a CUReT table.txt row has 5")
        idx.append(int(vals[0]))
        geo.append(vals[1:])
    if idx != list(range(1, len(idx) + 1)):
        raise ValueError(f"{path}: measurement indices are not 1..{len(idx)} in order")
    g = np.degrees(np.array(geo))
    theta_v, phi_v, theta_i, phi_i = g.T
    for name, t in (("theta_v", theta_v), ("theta_i", theta_i)):
        bad = np.flatnonzero((t < -1e-9) | (t > 90.0 + 1e-9))
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"{path}: line {rows[k][0]}: {name} = {t[k]:.6g} deg is outside [0, 90]")
    return np.clip(theta_i, 0.0, 90.0), np.clip(theta_v, 0.0, 90.0), lab_to_model_azimuth(phi_i, phi_v)


def read_sample_rows(path: Path | str, n_values: int, what: str) -> dict[int, np.ndarray]:
    """{sample number: its n_values numbers} of an abrdf.dat-like file (sample, then values)."""
    path = Path(path)
    out: dict[int, np.ndarray] = {}
    for line, vals in _numbers(path, what):
        if len(vals) != n_values + 1:
            raise ValueError(
                f"{path}: line {line}: {len(vals) - 1} values after the sample number, the geometry "
                f"table has {n_values} measurements"
            )
        s = vals[0]
        if s != int(s) or s < 1:
            raise ValueError(f"{path}: line {line}: sample number {s:g} is not a positive integer")
        if int(s) in out:
            raise ValueError(f"{path}: line {line}: sample {int(s)} appears twice")
        out[int(s)] = np.array(vals[1:])
    return out


def parse_samples(spec: str, available: Sequence[int]) -> list[int]:
    """Sample numbers of a --sample SPEC: `N`, `N,M`, `N-M`, combinations (`1,4-6`) or `all`;
    ValueError naming the part that is malformed or not in the file."""
    have = sorted(set(int(a) for a in available))
    text = str(spec).strip().lower()
    if text == "all":
        return have
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                got = list(range(a, b + 1))
            else:
                got = [int(part)]
        except ValueError:
            raise ValueError(f"--sample {spec!r}: {part!r} is not N, N-M or all") from None
        missing = [g for g in got if g not in have]
        if missing:
            raise ValueError(
                f"--sample {spec!r}: sample {missing[0]} is not in the file (samples {have[0]}-{have[-1]})"
            )
        out += [g for g in got if g not in out]
    if not out:
        raise ValueError(f"--sample {spec!r}: no sample given")
    return out


def _overflow(
    abrdf: Path, overflow: Sequence[Path] | None, n_values: int
) -> tuple[dict[int, np.ndarray] | None, str]:
    """{sample: max overflow percentage over the channels} and a description of the source."""
    paths = (
        list(overflow)
        if overflow
        else [abrdf.parent / f for f in OVERFLOW_FILES if (abrdf.parent / f).exists()]
    )
    if not paths:
        return None, (
            f"not checked: no overflow file ({', '.join(OVERFLOW_FILES)}) beside {abrdf.name}; "
            "saturated measurements cannot be recognised from abrdf.dat alone"
        )
    tables = [read_sample_rows(p, n_values, "CUReT overflow percentages") for p in paths]
    merged: dict[int, np.ndarray] = {}
    for t in tables:
        for s, v in t.items():
            merged[s] = np.maximum(merged[s], v) if s in merged else v
    return merged, "from " + ", ".join(p.name for p in paths) + " (largest channel)"


def read_curet(
    abrdf: Path | str,
    samples: str = "all",
    table: Path | str | None = None,
    overflow: Sequence[Path | str] | None = None,
    overflow_limit: float = OVERFLOW_LIMIT_PERCENT,
) -> list[Table]:
    """One Table per requested sample of a CUReT abrdf.dat (module docstring).

    table: the geometry table (default: table.txt beside abrdf.dat); samples: a --sample SPEC;
    overflow: CUReT overflow-percentage files (default: rover/gover/bover.dat beside abrdf.dat,
    when present). ValueError for a malformed file or spec, OSError for one that cannot be read."""
    abrdf = Path(abrdf)
    table_path = Path(table) if table is not None else abrdf.parent / "table.txt"
    if not table_path.exists():
        raise ValueError(f"{abrdf}: geometry table {table_path} not found (give it with --table)")
    theta_i, theta_r, phi_r = read_geometry(table_path)
    n_meas = theta_i.size
    brdf = read_sample_rows(abrdf, n_meas, "CUReT BRDF: sample number then one value per measurement")
    wanted = parse_samples(samples, list(brdf))
    over, over_text = _overflow(abrdf, [Path(p) for p in overflow] if overflow else None, n_meas)
    cos_i = np.cos(np.radians(theta_i))
    index = np.arange(1, n_meas + 1)
    out = []
    for s in wanted:
        b = brdf[s]
        keep = np.ones(n_meas, dtype=bool)
        excluded: list[Excluded] = []
        ov = over.get(s) if over is not None else None
        for k in range(n_meas):
            if ov is not None and ov[k] > overflow_limit:
                excluded.append(
                    Excluded(
                        k + 1, f"overflow: {ov[k]:.3g} % of the pixels above 240 (limit {overflow_limit:g} %)"
                    )
                )
                keep[k] = False
            elif not b[k] > 0.0:
                excluded.append(Excluded(k + 1, f"non-positive BRDF {b[k]:g} sr^-1"))
                keep[k] = False
            elif not cos_i[k] > 0.0:
                excluded.append(Excluded(k + 1, "theta_i = 90 deg: no irradiance"))
                keep[k] = False
        name = CURET_NAMES.get(s, f"sample {s}")
        out.append(
            Table(
                name=name,
                theta_i=theta_i[keep],
                theta_r=theta_r[keep],
                phi_r=phi_r[keep],
                value=(b * cos_i)[keep],
                stderr=None,
                rows=index[keep],
                excluded=excluded,
                source={
                    "format": "curet",
                    "path": str(abrdf),
                    "table": str(table_path),
                    "sample": s,
                    "name": name,
                    "value": "CUReT BRDF (sr^-1, mean of R, G, B) x cos(theta_i)",
                    "stderr": "none: error model estimated from the residuals",
                    "overflow": over_text,
                    "measurements": n_meas,
                },
            )
        )
    return out
