"""Session frames -> per-angle radiance -> normalised curve -> fits -> report.

`analyze(frames, config, session_info, ground_truth, out_dir)` takes plain frame records
(`analysis.frames.FrameRecord`, or dicts with the manifest's frame fields plus `path`), never the
acquisition package. Steps:

1. dark frames (kind "dark") -> mean dark rate image, subtracted from every light frame;
2. each visit (step) of the stage: its frames decoded, exposure and gain divided out, averaged;
3. the sample outline detected on the most frontal visit; every visit's window detected or
   predicted from the geometry (`analysis.window`), its statistics computed;
4. light drift corrected from repeated references or a return sweep (`analysis.normalise`);
5. visits at the same commanded angle combined (inverse-variance mean), normalised by the
   reference angle;
6. every requested model fitted to the valid angles (`analysis.fit`), ranked by AIC;
7. report.json and report.html written to out_dir (`analysis.report`), with the per-pixel
   roughness map when one is passed in (`roughness_map`, made by `analysis.maps` beforehand).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis.config import AnalysisConfig
from analysis.fit import FitResult, fit_models, rank_by_aic
from analysis.frames import FrameRecord, LinearFrame, average_frames, dark_rate_image, load_frame
from analysis.normalise import (
    Drift,
    combine,
    correct_drift,
    drift_from_references,
    drift_from_return_sweep,
    normalise,
)
from analysis.window import (
    SampleOutline,
    Window,
    add_texture_sampling,
    choose_window,
    detect_sample,
    fixed_window,
    outline_of,
    window_stats,
)

THUMB_WIDTH = 160
SAME_ANGLE_DEG = 1e-6


@dataclass
class Visit:
    """One stop of the stage (a step): its frames' combined statistics and a thumbnail."""

    step: int
    angle_deg: float
    measured_deg: float
    kind: str
    sweep: str
    t: float | None
    frames: int
    mean: float
    stderr: float
    stats: Any
    window: Window
    thumb: np.ndarray | None = None
    thumb_mask: np.ndarray | None = None


@dataclass
class Measurement:
    """One commanded angle after drift correction, combination and normalisation."""

    angle_deg: float
    measured_deg: float
    radiance: float
    radiance_stderr: float
    normalized: float
    stderr: float
    stderr_with_reference: float
    pixels: int
    frames: int
    valid: bool
    reason: str
    saturated_fraction: float
    black_fraction: float
    window_source: str
    window_bbox: tuple[int, int, int, int]
    window_note: str
    visits: int
    drift_factor: float = 1.0


@dataclass
class Report:
    """What `analyze` returns: the JSON document, the fits, and where the files went."""

    data: dict[str, Any]
    measurements: list[Measurement]
    fits: dict[str, FitResult]
    best_model: str | None
    json_path: Path | None
    html_path: Path | None
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0


def _as_records(frames: Sequence[FrameRecord | Mapping[str, Any]]) -> list[FrameRecord]:
    out = []
    for f in frames:
        out.append(f if isinstance(f, FrameRecord) else FrameRecord.from_mapping(f))
    return out


def _thumbnail(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Block-mean thumbnail (<= THUMB_WIDTH px wide) of an image and the block-any of a mask."""
    h, w = image.shape[:2]
    k = max(1, int(math.ceil(w / THUMB_WIDTH)))
    hh, ww = (h // k) * k, (w // k) * k
    if hh == 0 or ww == 0:
        return image.astype(np.float32), mask.copy()
    img = image[:hh, :ww].reshape(hh // k, k, ww // k, k).mean(axis=(1, 3), dtype=np.float64)
    msk = mask[:hh, :ww].reshape(hh // k, k, ww // k, k).any(axis=(1, 3))
    return img.astype(np.float32), msk


def _load_visit(recs: Sequence[FrameRecord], cfg: AnalysisConfig) -> list[LinearFrame]:
    return [load_frame(r, cfg.response, cfg.gamma, cfg.response_lut) for r in recs]


def _group(records: Sequence[FrameRecord]) -> list[list[FrameRecord]]:
    groups: dict[tuple[int, float, str, str], list[FrameRecord]] = {}
    for r in records:
        groups.setdefault((r.step, r.angle_deg, r.kind, r.sweep), []).append(r)
    return [sorted(g, key=lambda r: r.repeat) for _, g in sorted(groups.items(), key=lambda kv: kv[0])]


def measure_visits(
    records: Sequence[FrameRecord], cfg: AnalysisConfig, warnings: list[str]
) -> tuple[list[Visit], SampleOutline | None]:
    """Steps 1-3 of the module docstring: per-visit window statistics (no NaN; invalid with reason)."""
    darks = [r for r in records if r.kind == "dark"]
    lights = [r for r in records if r.kind != "dark"]
    if not lights:
        raise ValueError("analysis: the session holds no light frames")
    dark_rate = None
    if darks:
        dark_rate = dark_rate_image(_load_visit(darks, cfg))
        warnings.append(f"info: {len(darks)} dark frame(s) averaged and subtracted")
    groups = _group(lights)
    wc = cfg.window
    outline: SampleOutline | None = None
    cache: dict[int, Any] = {}
    if wc.mode == "auto":
        order = sorted(range(len(groups)), key=lambda i: abs(groups[i][0].angle))
        first_why = ""
        for i in order:
            if math.cos(math.radians(groups[i][0].angle)) < 0.2:
                break
            avg = average_frames(_load_visit(groups[i], cfg), dark_rate)
            cache[i] = avg
            region, why = detect_sample(avg.radiance, wc.min_pixels)
            first_why = first_why or f" (at {groups[i][0].angle:g} deg: {why})"
            if region.any():
                outline = outline_of(region, groups[i][0].angle)
                break
        if outline is None:
            warnings.append(f"sample not found in any frame{first_why}: every angle is invalid")
    visits = []
    for i, g in enumerate(groups):
        avg = cache.pop(i, None) or average_frames(_load_visit(g, cfg), dark_rate)
        theta = float(np.mean([r.angle for r in g]))
        if wc.mode == "fixed":
            assert wc.fixed is not None
            win = fixed_window(avg.radiance.shape, wc.fixed, theta)
        elif outline is None:
            win = Window(np.zeros(avg.radiance.shape, dtype=bool), (0, 0, 0, 0), "none", "sample not found")
        else:
            win = choose_window(avg.radiance, theta, outline, wc.margin_px, wc.min_pixels)
        st = window_stats(
            avg.radiance,
            avg.frames,
            avg.saturated,
            avg.black,
            win,
            wc.min_pixels,
            cfg.saturation_fraction,
            cfg.black_fraction,
            wc.subwindows,
        )
        times = [r.t_mid for r in g if r.t_mid is not None]
        thumb, tmask = _thumbnail(avg.radiance, win.mask)
        visits.append(
            Visit(
                step=g[0].step,
                angle_deg=float(g[0].angle_deg),
                measured_deg=theta,
                kind=g[0].kind,
                sweep=g[0].sweep,
                t=float(np.mean(times)) if times else None,
                frames=len(g),
                mean=st.mean,
                stderr=st.stderr,
                stats=st,
                window=win,
                thumb=thumb,
                thumb_mask=tmask,
            )
        )
    # eq. W1 of analysis.window: each window's texture-sampling error against the reference's
    sampled = add_texture_sampling([v.stats for v in visits], [v.measured_deg for v in visits],
                                   cfg.reference_angle_deg)
    for v, st in zip(visits, sampled, strict=True):
        v.stats, v.mean, v.stderr = st, st.mean, st.stderr
    return visits, outline


def estimate_drift(visits: Sequence[Visit], cfg: AnalysisConfig, warnings: list[str]) -> Drift:
    """Step 4: drift from references (>= 2 valid visits at the reference angle) or a return sweep."""
    if cfg.drift == "none":
        return Drift()
    ref = cfg.reference_angle_deg
    refs = [
        v
        for v in visits
        if v.stats.valid
        and v.t is not None
        and abs(v.angle_deg - ref) <= 0.5
        and v.kind in ("light", "reference")
    ]
    if len({v.t for v in refs}) >= 2:
        d = drift_from_references([v.t for v in refs], [v.mean for v in refs], [v.stderr for v in refs])
        if d.kind != "none":
            warnings.append("info: " + d.describe())
            return d
    fwd = {
        round(v.angle_deg, 6): v
        for v in visits
        if v.sweep == "forward" and v.kind == "light" and v.stats.valid and v.t is not None
    }
    ret = {
        round(v.angle_deg, 6): v
        for v in visits
        if v.sweep == "return" and v.kind == "light" and v.stats.valid and v.t is not None
    }
    pairs = [(fwd[a], ret[a]) for a in sorted(set(fwd) & set(ret))]
    if len(pairs) >= 2:
        t0_v = min(fwd.values(), key=lambda v: abs(v.angle_deg - ref))
        d = drift_from_return_sweep(
            [p[0].t for p in pairs],
            [p[0].mean for p in pairs],
            [p[0].stderr for p in pairs],
            [p[1].t for p in pairs],
            [p[1].mean for p in pairs],
            [p[1].stderr for p in pairs],
            t0=float(t0_v.t),
        )
        if d.kind != "none":
            warnings.append("info: " + d.describe())
            return d
    if any(v.sweep == "return" for v in visits) or len(refs) >= 2:
        warnings.append("drift could not be estimated (too few valid repeated measurements or no times)")
    return Drift()


def combine_visits(visits: Sequence[Visit], drift: Drift, cfg: AnalysisConfig) -> list[Measurement]:
    """Step 5: drift-corrected visits of one commanded angle combined, then normalised."""
    by_angle: dict[float, list[Visit]] = {}
    for v in visits:
        if v.kind != "light":
            continue
        by_angle.setdefault(round(v.angle_deg, 6), []).append(v)
    if not by_angle:
        raise ValueError("analysis: no light frames outside the reference/dark sets")
    rows = []
    for angle in sorted(by_angle):
        vs = by_angle[angle]
        ok = [v for v in vs if v.stats.valid]
        use = ok or vs
        vals = np.array([v.mean for v in use])
        ses = np.array([v.stderr for v in use])
        times = np.array([v.t if v.t is not None else drift.t0 for v in use])
        cv, cs = correct_drift(vals, ses, times, drift)
        dfac = float(np.mean(drift.factor(times)[0]))
        if ok:
            mean, se = combine(cv, cs)
        else:
            mean, se = float(cv[0]), float(cs[0])
        lead = use[0]
        reason = "" if ok else "; ".join(dict.fromkeys(v.stats.reason for v in vs))
        rows.append(
            Measurement(
                angle_deg=float(angle),
                measured_deg=float(np.mean([v.measured_deg for v in use])),
                radiance=float(mean),
                radiance_stderr=float(se),
                normalized=0.0,
                stderr=0.0,
                stderr_with_reference=0.0,
                pixels=int(sum(v.stats.pixels for v in use)),
                frames=int(sum(v.frames for v in use)),
                valid=bool(ok),
                reason=reason,
                saturated_fraction=float(max(v.stats.saturated_fraction for v in use)),
                black_fraction=float(max(v.stats.black_fraction for v in use)),
                window_source=lead.window.source,
                window_bbox=lead.window.bbox,
                window_note=lead.window.note,
                visits=len(use),
                drift_factor=dfac,
            )
        )
    return rows


def _normalise_rows(rows: list[Measurement], cfg: AnalysisConfig, warnings: list[str]) -> None:
    valid = [m.valid for m in rows]
    if not any(valid):
        return
    nm = normalise(
        np.array([m.radiance for m in rows]),
        np.array([m.radiance_stderr for m in rows]),
        [m.angle_deg for m in rows],
        valid,
        cfg.reference_angle_deg,
    )
    if nm.warning:
        warnings.append(nm.warning)
    for m, y, s, sr in zip(rows, nm.normalized, nm.stderr, nm.stderr_with_ref, strict=True):
        m.normalized, m.stderr, m.stderr_with_reference = float(y), float(s), float(sr)


def fixed_parameters(cfg: AnalysisConfig) -> dict[str, float]:
    """Parameters held fixed in every model that has them: wavelength plus `fixed_params`."""
    return {"wavelength": float(cfg.wavelength_um), **{k: float(v) for k, v in cfg.fixed_params.items()}}


def analyze(
    frames: Sequence[FrameRecord | Mapping[str, Any]],
    config: AnalysisConfig,
    session_info: Mapping[str, Any],
    ground_truth: Mapping[str, Any] | None,
    out_dir: Path | str | None,
    *,
    html: bool = True,
    roughness_map: Mapping[str, Any] | None = None,
) -> Report:
    """Run the whole analysis (module docstring) and write report.json / report.html into
    out_dir (None: write nothing). session_info: id, created, status, config summary, rig, and
    optional `warnings` (strings) and `frames` (commanded/measured angles) from the reader.
    html=False writes report.json only (tests, batch runs). roughness_map: optional per-pixel map
    made beforehand (`{"summary": map_summary.json dict, "files": {key: path}}`, e.g. from
    `analysis.maps.session.map_records`; or `{"model", "error"}`): it becomes report.json's `map`
    and report.html's "Roughness map" section, compared with the fit of the same model."""
    t0 = time.perf_counter()
    warnings: list[str] = [str(w) for w in session_info.get("warnings", [])]
    records = _as_records(frames)
    visits, outline = measure_visits(records, config, warnings)
    drift = estimate_drift(visits, config, warnings)
    rows = combine_visits(visits, drift, config)
    _normalise_rows(rows, config, warnings)
    invalid = [m for m in rows if not m.valid]
    if invalid:
        warnings.append(
            f"{len(invalid)} angle(s) left out of the fits: "
            + "; ".join(f"{m.angle_deg:g} deg ({m.reason})" for m in invalid)
        )
    good = [m for m in rows if m.valid]
    fits: dict[str, FitResult] = {}
    if len(good) >= 2:
        theta = np.clip([m.measured_deg for m in good], 0.0, 90.0)
        fc = config.fit
        fits = fit_models(
            config.models,
            theta,
            [m.normalized for m in good],
            [m.stderr for m in good],
            fixed_parameters(config),
            fc.tolerance,
            fc.max_evaluations,
            fc.multistart,
            fc.correlation_limit,
        )
    else:
        warnings.append(f"only {len(good)} valid angle(s): nothing fitted")
    for name, r in fits.items():
        warnings.extend(f"{name}: {w}" for w in r.warnings)
    ranking = rank_by_aic(fits)
    best = ranking[0][0] if ranking else None
    from analysis.report import build_report_data, write_report

    seconds = time.perf_counter() - t0
    data = build_report_data(
        session_info=session_info,
        config=config,
        measurements=rows,
        fits=fits,
        ranking=ranking,
        best_model=best,
        warnings=warnings,
        ground_truth=ground_truth,
        drift=drift,
        outline=outline,
        visits=visits,
        seconds=seconds,
        roughness_map=roughness_map,
    )
    json_path = html_path = None
    if out_dir is not None:
        json_path, html_path = write_report(
            Path(out_dir), data, rows, fits, visits, session_info, html=html, roughness_map=roughness_map
        )
    warnings = list(data["warnings"])
    return Report(data, rows, fits, best, json_path, html_path, warnings, time.perf_counter() - t0)
