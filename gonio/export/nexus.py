"""NeXus/HDF5 export with h5py.

Layout (NX_class attributes on every group; `default` attributes lead a viewer to the curve):

    /entry                         NXentry: title, experiment_identifier, start_time, program_name
      instrument                   NXinstrument
        stage                      NXpositioner: value (read-back, deg), target_value (commanded,
                                   deg), soft_limit_min/max, velocity (deg/s), identity (JSON)
        camera                     NXdetector: data (the frames: n x y x x[, channel], stored codes),
                                   count_time (s), gain, frame_angle (deg), frame_kind, black_level,
                                   saturation_value, identity (JSON)
        geometry                   NXcollection: rig, projection, rotation_axis, and the scene's
                                   geometry section when simulated
      sample                       NXsample: name, rotation_angle (deg), material (sim: truth)
      data                         NXdata: signal radiance, radiance_errors (its stderr), axis angle
                                   (deg), measured_angle, normalized + normalized_errors, valid
      frames                       NXdata: the image stack (a link to instrument/camera/data)
      config                       NXnote: the resolved config, application/json
      analysis                     NXprocess: program, version, date, report (NXnote, report.json)
        fits/<model>               NXcollection: one field per parameter (value; attributes units,
                                   stderr, ci95 when known), rmse, aic, angles/predicted/residuals

A null of the report (an unknown stderr) is left out, never written as NaN.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gonio.export.dataset import ExportInput, frame_stack, load_input


def _group(parent: Any, name: str, nx_class: str) -> Any:
    g = parent.create_group(name)
    g.attrs["NX_class"] = nx_class
    return g


def _field(group: Any, name: str, value: Any, units: str | None = None, **attrs: Any) -> Any:
    ds = group.create_dataset(name, data=value)
    if units is not None:
        ds.attrs["units"] = units
    for key, v in attrs.items():
        ds.attrs[key] = v
    return ds


def _note(parent: Any, name: str, document: Any) -> None:
    note = _group(parent, name, "NXnote")
    note.create_dataset("type", data="application/json")
    note.create_dataset("data", data=json.dumps(document, sort_keys=True, allow_nan=False))


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and bool(np.isfinite(value))


def _write_instrument(entry: Any, data: ExportInput, stack: np.ndarray | None) -> None:
    cols = data.columns
    inst = _group(entry, "instrument", "NXinstrument")
    rig = data.start.get("rig") or (data.report.get("session") or {}).get("rig") or {}
    stage_cfg = data.config.get("stage") or {}
    stage = _group(inst, "stage", "NXpositioner")
    stage.create_dataset("name", data=str(stage_cfg.get("backend", "")))
    _field(stage, "value", cols["measured_deg"], "deg")
    _field(stage, "target_value", cols["angle_deg"], "deg")
    for key, nx in (("min_deg", "soft_limit_min"), ("max_deg", "soft_limit_max")):
        if _finite(stage_cfg.get(key)):
            _field(stage, nx, float(stage_cfg[key]), "deg")
    if _finite(stage_cfg.get("profile_velocity_deg_s")):
        _field(stage, "velocity", float(stage_cfg["profile_velocity_deg_s"]), "deg/s")
    stage.create_dataset("identity", data=json.dumps(rig.get("stage") or {}, sort_keys=True))

    camera_cfg = data.config.get("camera") or {}
    cam = _group(inst, "camera", "NXdetector")
    cam.create_dataset("description", data=str(camera_cfg.get("backend", "")))
    cam.create_dataset("identity", data=json.dumps(rig.get("camera") or {}, sort_keys=True))
    if stack is not None:
        ds = cam.create_dataset("data", data=stack, chunks=(1, *stack.shape[1:]), compression="gzip",
                                compression_opts=1, shuffle=True)
        ds.attrs["units"] = "counts"
        frames = data.frames
        _field(cam, "count_time", np.asarray([f.exposure_s for f in frames], dtype=np.float64), "s")
        _field(cam, "gain", np.asarray([f.gain for f in frames], dtype=np.float64))
        _field(cam, "frame_angle", np.asarray([f.measured_deg for f in frames], dtype=np.float64), "deg")
        _field(cam, "frame_target_angle", np.asarray([f.angle_deg for f in frames], dtype=np.float64), "deg")
        cam.create_dataset("frame_kind", data=np.asarray([f.kind for f in frames], dtype=object),
                           dtype=_str_dtype())
        cam.create_dataset("frame_file", data=np.asarray([Path(f.path).name for f in frames], dtype=object),
                           dtype=_str_dtype())
        meta = frames[0].meta
        if _finite(meta.get("black_level")):
            _field(cam, "black_level", float(meta["black_level"]), "counts")
        level = meta.get("saturation_level", meta.get("white_level"))
        if _finite(level):
            _field(cam, "saturation_value", float(level), "counts")
        cam.create_dataset("pixel_format", data=str(meta.get("pixel_format", "")))

    geo = _group(inst, "geometry", "NXcollection")
    scene_geo = (data.config.get("scene") or {}).get("geometry") or {}
    _field(geo, "rotation_axis", np.asarray([0.0, 1.0, 0.0]), description="sample rotation axis (y, up)")
    geo.create_dataset("rig", data=str(scene_geo.get("rig", "colocated")))
    for key, value in scene_geo.items():
        if key == "rig":
            continue
        if _finite(value):
            unit = "deg" if key.endswith("_deg") else "mm" if key.endswith("_mm") else None
            _field(geo, key, float(value), unit)
        elif isinstance(value, str):
            geo.create_dataset(key, data=value)


def _str_dtype() -> Any:
    import h5py

    return h5py.string_dtype()


def _write_fits(process: Any, fits: dict[str, Any]) -> None:
    group = _group(process, "fits", "NXcollection")
    for name, fit in fits.items():
        g = _group(group, name, "NXcollection")
        g.attrs["model"] = str(fit.get("model", name))
        for pname, p in (fit.get("params") or {}).items():
            if not _finite(p.get("value")):
                continue
            ds = _field(g, pname, float(p["value"]), str(p.get("unit") or ""))
            if _finite(p.get("stderr")):
                ds.attrs["stderr"] = float(p["stderr"])
            ci = p.get("ci95")
            if isinstance(ci, list) and len(ci) == 2 and all(_finite(v) for v in ci):
                ds.attrs["ci95"] = np.asarray(ci, dtype=np.float64)
            ds.attrs["derived"] = bool(p.get("derived", False))
        for key in ("rmse", "chi2", "chi2_reduced", "aic", "bic"):
            if _finite(fit.get(key)):
                _field(g, key, float(fit[key]))
        for key, unit in (("angles_deg", "deg"), ("predicted", "1"), ("residuals", "1")):
            values = fit.get(key) or []
            if values and all(_finite(v) for v in values):
                _field(g, key, np.asarray(values, dtype=np.float64), unit)


def write_nexus(source: str | Path | ExportInput, out: str | Path, frames: bool = True) -> Path:
    """Write the NeXus/HDF5 file (module docstring) of a session or report to `out` (not
    overwritten: an existing file is an error). Returns the path written."""
    import h5py

    data = source if isinstance(source, ExportInput) else load_input(source, frames=frames)
    out = Path(out)
    if out.exists():
        raise ValueError(f"{out}: exists; not overwritten")
    stack = frame_stack(data.frames) if frames and data.frames else None
    cols, report = data.columns, data.report
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["default"] = "entry"
            f.attrs["creator"] = "goniorig"
            entry = _group(f, "entry", "NXentry")
            entry.attrs["default"] = "data"
            entry.create_dataset("title", data=f"goniorig session {data.session_id}")
            entry.create_dataset("experiment_identifier", data=data.session_id)
            created = (report.get("session") or {}).get("created")
            if created:
                entry.create_dataset("start_time", data=str(created))
            software = report.get("software") or {}
            entry.create_dataset("program_name", data=str(software.get("name", "goniorig")))
            _write_instrument(entry, data, stack)

            sample = _group(entry, "sample", "NXsample")
            sample.create_dataset("name", data=data.session_id)
            _field(sample, "rotation_angle", cols["measured_deg"], "deg")
            truth = report.get("ground_truth")
            if truth:
                sample.create_dataset("material", data=json.dumps(truth, sort_keys=True))

            nxdata = _group(entry, "data", "NXdata")
            nxdata.attrs["signal"] = "radiance"
            nxdata.attrs["axes"] = ["angle"]
            nxdata.attrs["angle_indices"] = 0
            _field(nxdata, "radiance", cols["radiance"], "full-scale units / s at unit gain",
                   long_name="window mean radiance")
            _field(nxdata, "radiance_errors", cols["radiance_stderr"], "full-scale units / s at unit gain")
            _field(nxdata, "angle", cols["angle_deg"], "deg", long_name="commanded sample angle")
            _field(nxdata, "measured_angle", cols["measured_deg"], "deg")
            _field(nxdata, "normalized", cols["normalized"], "1")
            _field(nxdata, "normalized_errors", cols["stderr"], "1")
            _field(nxdata, "valid", cols["valid"])
            nxdata.create_dataset("reason", data=np.asarray(cols["reason"], dtype=object), dtype=_str_dtype())

            if stack is not None:
                fr = _group(entry, "frames", "NXdata")
                fr["data"] = f["/entry/instrument/camera/data"]
                fr["frame_angle"] = f["/entry/instrument/camera/frame_angle"]
                fr.attrs["signal"] = "data"
                fr.attrs["axes"] = ["frame_angle", ".", "."] + (["."] if stack.ndim == 4 else [])
                fr.attrs["frame_angle_indices"] = 0

            _note(entry, "config", data.config)
            process = _group(entry, "analysis", "NXprocess")
            process.create_dataset("program", data="goniorig analyze")
            process.create_dataset("version", data=str(software.get("version", "")))
            process.create_dataset("date", data=str(report.get("generated", "")))
            _note(process, "report", report)
            _write_fits(process, report.get("fits") or {})
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
