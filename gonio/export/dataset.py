"""A session or a report as plain arrays (`load_input`) and as an xarray.Dataset (`open_dataset`).

Input paths: a session folder (its report is `SESSION/analysis/report.json`), a report folder
(holding report.json) or a report.json file. The frames need the session: a report names its
session's path (`session.path`), used when that folder still exists.

Dataset layout: dimension `angle` (the commanded angles of `measurements`, deg) with coordinate
`measured_deg`; one variable per numeric measurement field (`radiance`, `radiance_stderr`,
`normalized`, `stderr`, `stderr_with_reference`, `saturated_fraction`, `black_fraction`,
`drift_factor`, `pixels`, `frames`, `visits`), `valid` (bool) and `reason` (str). With
`frames=True` also `frame_pixels` (frame, y, x[, channel]) with per-frame coordinates
`frame_angle_deg`, `frame_measured_deg`, `frame_kind`, `frame_step`, `frame_repeat`,
`frame_exposure_s`, `frame_gain`. Attributes: `session_id`, `schema`, `best_model`, and as JSON
strings `config` (the resolved config), `fits` and `ground_truth`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPORT = "report.json"
NUMERIC_FIELDS = (
    "radiance",
    "radiance_stderr",
    "normalized",
    "stderr",
    "stderr_with_reference",
    "saturated_fraction",
    "black_fraction",
    "drift_factor",
)
COUNT_FIELDS = ("pixels", "frames", "visits")
UNITS = {
    "angle": "deg",
    "measured_deg": "deg",
    "radiance": "full-scale units / s at unit gain",
    "radiance_stderr": "full-scale units / s at unit gain",
    "normalized": "1",
    "stderr": "1",
    "stderr_with_reference": "1",
    "saturated_fraction": "1",
    "black_fraction": "1",
    "drift_factor": "1",
}


@dataclass
class ExportInput:
    """What every exporter writes: the report document, the per-angle columns (numpy arrays,
    one entry per commanded angle, ascending), and the session's frames and config when found."""

    report: dict[str, Any]
    report_path: Path
    columns: dict[str, np.ndarray]
    session_path: Path | None = None
    config: dict[str, Any] = field(default_factory=dict)
    start: dict[str, Any] = field(default_factory=dict)
    frames: list[Any] = field(default_factory=list)

    @property
    def session_id(self) -> str:
        """The session's id (from the report)."""
        return str((self.report.get("session") or {}).get("id", ""))


def _find_report(path: Path) -> tuple[Path, Path | None]:
    """(report.json, session folder or None) for a session folder, report folder or file."""
    if path.is_file():
        return path, None
    if not path.exists():
        raise ValueError(f"{path}: no such session or report")
    if (path / "manifest.jsonl").is_file():
        report = path / "analysis" / REPORT
        if not report.is_file():
            raise ValueError(f"{path}: no {report.relative_to(path)}; run `gonio analyze {path}` first")
        return report, path
    if (path / REPORT).is_file():
        return path / REPORT, None
    raise ValueError(f"{path}: neither a session (manifest.jsonl) nor a report folder ({REPORT})")


def _read_report(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(data, dict) or not str(data.get("schema", "")).startswith("goniorig-report/"):
        raise ValueError(f"{path}: not a goniorig report (no 'schema': 'goniorig-report/...')")
    if not isinstance(data.get("measurements"), list):
        raise ValueError(f"{path}: measurements: missing or not a list")
    return data


def report_columns(report: dict[str, Any], source: str = "report") -> dict[str, np.ndarray]:
    """The measurements of a report as columns: angle_deg, measured_deg, NUMERIC_FIELDS (float64),
    COUNT_FIELDS (int64), valid (bool), reason (str). A missing or null number is an error."""
    rows = report["measurements"]
    cols: dict[str, list[Any]] = {k: [] for k in ("angle_deg", "measured_deg", *NUMERIC_FIELDS)}
    cols.update({k: [] for k in (*COUNT_FIELDS, "valid", "reason")})
    for i, row in enumerate(rows):
        for key in ("angle_deg", "measured_deg", *NUMERIC_FIELDS, *COUNT_FIELDS):
            value = row.get(key)
            if not isinstance(value, int | float) or isinstance(value, bool) or not np.isfinite(value):
                raise ValueError(f"{source}: measurements[{i}].{key}: not a finite number ({value!r})")
            cols[key].append(value)
        cols["valid"].append(bool(row.get("valid", False)))
        cols["reason"].append(str(row.get("reason", "")))
    out: dict[str, np.ndarray] = {}
    for key, values in cols.items():
        if key in COUNT_FIELDS:
            out[key] = np.asarray(values, dtype=np.int64)
        elif key == "valid":
            out[key] = np.asarray(values, dtype=bool)
        elif key == "reason":
            out[key] = np.asarray(values, dtype=str)
        else:
            out[key] = np.asarray(values, dtype=np.float64)
    return out


def load_input(path: str | Path, frames: bool = True) -> ExportInput:
    """Read the report (and, when found, the session: config, start record, verified frames).

    A session folder without a report, a report that is not goniorig's, or a measurement with a
    missing number raise ValueError naming the file and key."""
    report_path, session = _find_report(Path(path))
    report = _read_report(report_path)
    if session is None:
        recorded = Path(str((report.get("session") or {}).get("path", "")))
        if str(recorded) and (recorded / "manifest.jsonl").is_file():
            session = recorded
    data = ExportInput(report, report_path, report_columns(report, str(report_path)), session)
    if session is not None:
        from acquisition.reader import read_session

        sd = read_session(session, verify=frames)
        data.start, data.config = sd.start, sd.config
        data.frames = list(sd.frames) if frames else []
    return data


def read_frame_pixels(entry: Any) -> np.ndarray:
    """The stored pixel codes of one frame (PNG/TIFF as decoded, RAW as the CFA mosaic)."""
    from analysis.frames import read_pixels, read_raw_cfa
    from analysis.raw_validate import is_raw_suffix

    path = Path(entry.path)
    if entry.meta.get("pixel_format") == "raw" or is_raw_suffix(path.suffix):
        return read_raw_cfa(path)[4]
    return read_pixels(path)


def frame_stack(frames: list[Any]) -> np.ndarray:
    """All frames as one array (n, y, x[, channel]); frames of different shape or type: ValueError."""
    if not frames:
        raise ValueError("no verified frames to stack")
    images = [read_frame_pixels(f) for f in frames]
    first = images[0]
    for f, im in zip(frames, images, strict=True):
        if im.shape != first.shape or im.dtype != first.dtype:
            raise ValueError(
                f"{f.path}: frame {im.shape} {im.dtype} differs from the first frame "
                f"{first.shape} {first.dtype}: cannot stack"
            )
    return np.stack(images)


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, allow_nan=False)


def to_dataset(data: ExportInput, frames: bool = False) -> Any:
    """The xarray.Dataset of `data` (module docstring)."""
    import xarray as xr

    cols = data.columns
    coords: dict[str, Any] = {
        "angle": ("angle", cols["angle_deg"], {"units": "deg", "long_name": "commanded sample angle"}),
        "measured_deg": ("angle", cols["measured_deg"], {"units": "deg", "long_name": "read-back angle"}),
    }
    variables: dict[str, Any] = {}
    for key in (*NUMERIC_FIELDS, *COUNT_FIELDS, "valid", "reason"):
        attrs = {"units": UNITS[key]} if key in UNITS else {}
        variables[key] = ("angle", cols[key], attrs)
    variables["radiance"][2]["ancillary_variables"] = "radiance_stderr"
    if frames and data.frames:
        stack = frame_stack(data.frames)
        dims = ("frame", "y", "x", "channel")[: stack.ndim]
        variables["frame_pixels"] = (dims, stack, {"long_name": "stored pixel codes"})
        per_frame = {
            "frame_angle_deg": [f.angle_deg for f in data.frames],
            "frame_measured_deg": [f.measured_deg for f in data.frames],
            "frame_exposure_s": [f.exposure_s for f in data.frames],
            "frame_gain": [f.gain for f in data.frames],
        }
        for key, values in per_frame.items():
            coords[key] = ("frame", np.asarray(values, dtype=np.float64))
        coords["frame_step"] = ("frame", np.asarray([f.step for f in data.frames], dtype=np.int64))
        coords["frame_repeat"] = ("frame", np.asarray([f.repeat for f in data.frames], dtype=np.int64))
        coords["frame_kind"] = ("frame", np.asarray([f.kind for f in data.frames], dtype=str))
    report = data.report
    attrs = {
        "title": f"goniorig session {data.session_id}",
        "session_id": data.session_id,
        "schema": str(report.get("schema", "")),
        "best_model": str(report.get("best_model") or ""),
        "config": _json(data.config),
        "fits": _json(report.get("fits") or {}),
        "ground_truth": _json(report.get("ground_truth")),
        "source": "goniorig",
    }
    return xr.Dataset(variables, coords=coords, attrs=attrs)


def open_dataset(path: str | Path, frames: bool = False) -> Any:
    """Open a session folder, a report folder or a report.json as an xarray.Dataset (module
    docstring); frames=True adds the image stack (needs the session)."""
    data = load_input(path, frames=frames)
    if frames and data.session_path is None:
        raise ValueError(f"{path}: frames asked for, but the report's session folder is not found")
    return to_dataset(data, frames=frames)
