"""Session frames -> per-angle radiance -> normalised curve -> fits (an `AnalysisResult`).

`analyze(frames, config, session_info, ground_truth, geometry=...)` takes plain frame records
(`analysis.frames.FrameRecord`, or dicts with the manifest's frame fields plus `path`), never the
acquisition package. Steps:

1. dark frames (kind "dark") -> mean dark rate image, subtracted from every light frame;
2. each visit (step) of the stage: its frames decoded (DECODE_AHEAD visits ahead, in a worker
   thread: the frames stream, four visits in memory plus those the outline search decoded),
   exposure and gain divided out, averaged;
3. the sample outline detected on the most frontal visit; every visit's window detected (in a
   second worker thread, one visit ahead of its statistics; inside the box the geometry predicts,
   `analysis.window.expected_box`) or predicted from the geometry (`analysis.window`), its
   statistics computed; the fitter's import runs in a third thread meanwhile (`preload_fitting`);
4. light drift corrected from repeated references or a return sweep (`analysis.normalise`);
5. visits at the same commanded angle combined (inverse-variance mean), normalised by the
   reference angle;
6. every requested model fitted to the valid angles (`analysis.fitting`), ranked by AIC;
Writing report.json and report.html is a separate step: `analysis.report.write_report(result,
out_dir)`, with the per-pixel roughness map when one was passed in (made by `analysis.maps`).
Each measurement's (theta_i, theta_r, phi_r) comes from its measured stage angle and the
session's geometry (`analysis.models.RigGeometry`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.config import AnalysisConfig
from analysis.frames import (
    FrameError,
    FrameRecord,
    LinearFrame,
    average_frames,
    check_shape,
    dark_rate_image,
    load_frame_checked,
    longest_darks,
)
from analysis.models.geometry import COLOCATED, RigGeometry
from analysis.normalise import (
    Drift,
    combine,
    correct_drift,
    drift_from_references,
    drift_from_return_sweep,
    normalise,
)
from analysis.outcome import AnalysisResult, Measurement, Visit
from analysis.window import (
    SampleOutline,
    Window,
    WindowStats,
    add_texture_sampling,
    choose_window,
    detect_sample,
    expected_box,
    fixed_window,
    outline_of,
    window_stats,
)

if TYPE_CHECKING:
    from analysis.fitting import FitResult

THUMB_WIDTH = 160
DARK_FLOOR_FRACTION = 0.25  # dark frames more clipped at black than this read high (warned)
SAME_ANGLE_DEG = 1e-6
# visits decoded ahead of the one being averaged: 2 keeps the decoding worker busy while this
# thread waits on a detection (1 locks the three stages into step)
DECODE_AHEAD = 2


def preload_fitting(error_model: str = "auto") -> threading.Thread:
    """Start importing the fitter (analysis.fitting, and its misfit error model unless
    `error_model` is "measured"; scipy.special is most of it, ~0.15 s) in a background thread, so
    that the import overlaps decoding and measuring the frames (OpenCV, LibRaw and numpy's kernels
    release the GIL). `_fit` imports them as usual: an import still running is waited for (Python's
    module lock), one that failed is retried there and raises there. Returns the thread."""

    def run() -> None:
        try:
            import analysis.fitting  # noqa: F401
            import analysis.fitting.regime  # noqa: F401

            if error_model != "measured":
                import analysis.fitting.misfit  # noqa: F401
        except Exception:  # noqa: BLE001 (the main thread's own import reports it)
            pass

    thread = threading.Thread(target=run, name="fitting-import")
    thread.start()
    return thread


def _as_records(frames: Sequence[FrameRecord | Mapping[str, Any]]) -> list[FrameRecord]:
    out = []
    for f in frames:
        out.append(f if isinstance(f, FrameRecord) else FrameRecord.from_mapping(f))
    return out


def _thumbnail(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Block-mean thumbnail (<= THUMB_WIDTH px wide; k x k blocks, OpenCV's area resampling, float32)
    of an image and the block-any of a mask (rows, then columns: two cheap reductions)."""
    import cv2  # the area resampling only

    h, w = image.shape[:2]
    k = max(1, int(math.ceil(w / THUMB_WIDTH)))
    hh, ww = (h // k) * k, (w // k) * k
    if hh == 0 or ww == 0:
        return image.astype(np.float32), mask.copy()
    img = image[:hh, :ww]  # OpenCV reads the rows in place (no contiguous copy of the frame)
    img = img if img.dtype == np.float32 and img.strides[1] == 4 else np.ascontiguousarray(img, np.float32)
    small = cv2.resize(img, (ww // k, hh // k), interpolation=cv2.INTER_AREA) if k > 1 else img.copy()
    return small, _block_any(mask[:hh, :ww], k)


def _block_any(mask: np.ndarray, k: int) -> np.ndarray:
    """Whether each k x k block of `mask` (sides multiples of k) holds a True pixel, from the
    blocks of its bounding box only (the mask is empty outside it)."""
    h, w = mask.shape
    out = np.zeros((h // k, w // k), dtype=bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return out
    by0, by1 = rows[0] // k, rows[-1] // k + 1
    bx0, bx1 = cols[0] // k, cols[-1] // k + 1
    part = mask[by0 * k : by1 * k, bx0 * k : bx1 * k]
    ny, nx = by1 - by0, bx1 - bx0
    out[by0:by1, bx0:bx1] = part.reshape(ny, k, nx * k).any(axis=1).reshape(ny, nx, k).any(axis=2)
    return out


Decoded = LinearFrame | FrameError  # one frame file decoded, or why it could not be


class _Excluded:
    """Frames left out with their reasons (a damaged frame excludes itself, not the session); the
    first decoded frame fixes the session's frame shape. With a fixed window only its box is read
    (`box`, x0, y0, x1, y1: a RAW file window-only, no full-frame array); `origin` is where it lies."""

    def __init__(
        self,
        warnings: list[str],
        box: tuple[int, int, int, int] | None = None,
        decoded: dict[str, LinearFrame] | None = None,
    ) -> None:
        self.warnings = warnings
        self.decoded = decoded if box is None else None  # frames decoded before (the map's), by path
        self.shape: tuple[int, ...] | None = None
        self.reasons: dict[int, list[str]] = {}
        self.box = box
        self.origin = (0, 0)
        self._flat: np.ndarray | None = None  # the flat field, read once (analysis.radiometry.flat)

    def decode(self, recs: Sequence[FrameRecord], cfg: AnalysisConfig) -> list[tuple[FrameRecord, Decoded]]:
        """Each record's decoded frame or its FrameError. Its only state change is taking a frame
        the map decoded out of `decoded` (each is used once; one decoding thread runs at a time);
        the shape check, the bookkeeping and the flat field are `accept`'s."""
        out: list[tuple[FrameRecord, Decoded]] = []
        for r in recs:
            # a frame the map decoded already (load_frame, same arguments) is used once and let go
            ready = self.decoded.pop(str(r.path), None) if self.decoded is not None else None
            if ready is not None:
                out.append((r, ready))
                continue
            try:
                frame = load_frame_checked(r, cfg.response, cfg.gamma, cfg.response_lut, None, self.box)
            except FrameError as exc:
                out.append((r, exc))
                continue
            out.append((r, frame))
        return out

    def load(self, recs: Sequence[FrameRecord], cfg: AnalysisConfig) -> list[LinearFrame]:
        """`decode` then `accept`."""
        return self.accept(self.decode(recs, cfg), cfg)

    def accept(
        self, decoded: Sequence[tuple[FrameRecord, Decoded]], cfg: AnalysisConfig
    ) -> list[LinearFrame]:
        """The usable frames of `decode`'s output, in order: a failed decode or a frame whose shape
        differs from the session's (the first accepted frame's) is left out with its reason."""
        out = []
        for r, frame in decoded:
            if not isinstance(frame, FrameError):
                try:
                    check_shape(r, frame, self.shape)
                except FrameError as exc:
                    frame = exc
            if isinstance(frame, FrameError):
                self.warnings.append(f"frame excluded: {frame}")
                self.reasons.setdefault(r.step, []).append(str(frame))
                continue
            self.shape = self.shape or (frame.full_shape or frame.signal.shape)
            self.origin = frame.origin
            if cfg.flat is not None:
                frame = self._flat_corrected(frame, r, cfg.flat)
            out.append(frame)
        return out

    def _flat_corrected(self, frame: LinearFrame, r: FrameRecord, flat_spec: str) -> LinearFrame:
        """`frame` divided by the flat field (analysis.radiometry.flat), the file read once."""
        from analysis.radiometry.files import file_path
        from analysis.radiometry.flat import apply_flat, read_flat

        if self._flat is None:
            self._flat, _ = read_flat(file_path(flat_spec, "analysis.flat"))
        return apply_flat(frame, self._flat, str(r.path))


def _excluded_visit(g: Sequence[FrameRecord], reasons: Sequence[str]) -> Visit:
    """An invalid visit whose every frame was excluded (zeros, never NaN; the reasons kept)."""
    why = "every frame excluded: " + "; ".join(reasons)
    empty = np.zeros((1, 1), dtype=np.float32)
    st = WindowStats(0.0, 0.0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, why)
    win = Window(np.zeros((1, 1), dtype=bool), (0, 0, 0, 0), "none", why)
    theta = float(np.mean([r.angle for r in g]))
    times = [r.t_mid for r in g if r.t_mid is not None]
    return Visit(
        step=g[0].step, angle_deg=float(g[0].angle_deg), measured_deg=theta, kind=g[0].kind,
        sweep=g[0].sweep, t=float(np.mean(times)) if times else None, frames=0, mean=0.0, stderr=0.0,
        stats=st, window=win, thumb=empty, thumb_mask=np.zeros((1, 1), dtype=bool),
    )


def _average(
    frames: Sequence[LinearFrame], dark_rate: np.ndarray | None, record: FrameRecord, cfg: AnalysisConfig
) -> Any:
    """A visit's mean radiance image: the HDR merge when it is bracketed (analysis.radiometry.hdr,
    with the clip level of the visit's first frame `record`)."""
    from analysis.radiometry.hdr import clip_signal, is_bracketed, merge_visit

    if is_bracketed(frames):
        clip = clip_signal(record.meta, cfg.response, cfg.gamma, cfg.response_lut)
        return merge_visit(frames, dark_rate, clip)
    return average_frames(frames, dark_rate)


def _group(records: Sequence[FrameRecord]) -> list[list[FrameRecord]]:
    groups: dict[tuple[int, float, str, str], list[FrameRecord]] = {}
    for r in records:
        groups.setdefault((r.step, r.angle_deg, r.kind, r.sweep), []).append(r)
    return [sorted(g, key=lambda r: r.repeat) for _, g in sorted(groups.items(), key=lambda kv: kv[0])]


def _detects(
    g: Sequence[FrameRecord], cfg: AnalysisConfig, geometry: RigGeometry, outline: SampleOutline | None
) -> bool:
    """Whether `_measure_visit` detects the sample in this visit's frame: `choose_window`'s case
    (an automatic window, the outline known, the sample not edge-on)."""
    if cfg.window.mode == "fixed" or outline is None:
        return False
    view = float(geometry.view_deg(float(np.mean([r.angle for r in g]))))
    return not bool(np.cos(np.radians(view)) * outline.width_at(0.0) < 1.0)


def _measure_visit(
    g: Sequence[FrameRecord],
    avg: Any,
    cfg: AnalysisConfig,
    geometry: RigGeometry,
    outline: SampleOutline | None,
    excluded: _Excluded,
    found: tuple[np.ndarray, str] | None,
) -> Visit:
    """Step 3 for one visit: its window (fixed, detected or predicted; `found` is a detection
    already made on `avg`) and statistics, and its thumbnail."""
    wc = cfg.window
    theta = float(np.mean([r.angle for r in g]))
    view = float(geometry.view_deg(theta))
    if wc.mode == "fixed":
        assert wc.fixed is not None
        (ox, oy), (x, y, w, h) = excluded.origin, wc.fixed  # only the window's box was read
        win = fixed_window(avg.radiance.shape, (x - ox, y - oy, w, h), view)
    elif outline is None:
        win = Window(np.zeros(avg.radiance.shape, dtype=bool), (0, 0, 0, 0), "none", "sample not found")
    else:
        win = choose_window(avg.radiance, view, outline, wc.margin_px, wc.min_pixels, found)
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
    if excluded.box is not None and win.mask.any():  # the box's coordinates -> the frame's
        (ox, oy), b = excluded.origin, win.bbox
        win = Window(win.mask, (b[0] + ox, b[1] + oy, b[2] + ox, b[3] + oy), win.source, win.note)
    return Visit(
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


def measure_visits(
    records: Sequence[FrameRecord],
    cfg: AnalysisConfig,
    warnings: list[str],
    geometry: RigGeometry = COLOCATED,
    decoded: dict[str, LinearFrame] | None = None,
) -> tuple[list[Visit], SampleOutline | None]:
    """Steps 1-3 of the module docstring: per-visit window statistics (no NaN; invalid with reason).

    decoded: frames already decoded by `load_frame` with this configuration's response (the map's,
    `analysis.maps.session.map_frames`), keyed by str(record.path): used instead of decoding the
    file again and removed from the dict once used (not with a fixed window, which reads a box).

    The window's foreshortening follows the view angle theta - alpha between the sample normal and
    the camera (`geometry.view_deg`): the outline is taken from the most frontal view."""
    darks = [r for r in records if r.kind == "dark"]
    lights = [r for r in records if r.kind != "dark"]
    if not lights:
        raise ValueError("analysis: the session holds no light frames")
    dark_rate = None
    wc = cfg.window
    box = wc.read_box()  # a fixed window reads only its box (every number the same)
    excluded = _Excluded(warnings, box, decoded)
    if darks:
        dark_frames = excluded.load(darks, cfg)
        dark_rate = dark_rate_image(dark_frames) if dark_frames else None
    if darks and dark_rate is not None:
        warnings.append(f"info: {len(darks)} dark frame(s) averaged and subtracted")
        floor = float(np.mean([f.black.mean() for f in longest_darks(dark_frames)]))
        if floor > DARK_FLOOR_FRACTION:
            warnings.append(
                f"dark frames: {100 * floor:.0f} % of their pixels at the floor: a camera that clips at its "
                "black level reads its dark signal high there; record them bracketed or at a longer exposure"
            )
    groups = _group(lights)
    outline: SampleOutline | None = None
    cache: dict[int, Any] = {}
    detected: dict[int, tuple[np.ndarray, str]] = {}
    # one decoding worker for every visit, the outline's too (`decode` runs in it only): it decodes
    # the streaming loop's first visit while this thread detects the outline, then visit i + 1's
    # while visit i is measured
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="decode")
    ahead: dict[int, Future[list[tuple[FrameRecord, Decoded]]]] = {}

    def fetch(k: int) -> None:
        """Queue visit k's decoding (once; not when it is held already or excluded)."""
        held = k in ahead or k in cache
        if k < len(groups) and not held and groups[k][0].step not in excluded.reasons:
            ahead[k] = pool.submit(excluded.decode, groups[k], cfg)

    try:
        if wc.mode == "auto":
            views = [float(geometry.view_deg(g[0].angle)) for g in groups]
            lit = [math.cos(math.radians(g[0].angle)) for g in groups]
            order = sorted(range(len(groups)), key=lambda i: (abs(views[i]), abs(groups[i][0].angle)))
            first_why = ""
            for i in order:
                if math.cos(math.radians(views[i])) < 0.2:
                    break
                if lit[i] < 0.2:  # seen but barely lit (camera on the normal at grazing light)
                    continue
                fetch(i)
                fetch(1 if i == 0 else 0)  # the streaming loop's first visit, meanwhile
                job = ahead.pop(i, None)
                loaded = excluded.load(groups[i], cfg) if job is None else excluded.accept(job.result(), cfg)
                if not loaded:
                    continue
                avg = _average(loaded, dark_rate, groups[i][0], cfg)
                cache[i] = avg
                region, why = detect_sample(avg.radiance, wc.min_pixels)
                detected[i] = (region, why)  # choose_window reuses it for this visit
                first_why = first_why or f" (at {groups[i][0].angle:g} deg: {why})"
                if region.any():
                    outline = outline_of(region, views[i], avg.radiance)
                    break
            if outline is None:
                warnings.append(f"sample not found in any frame{first_why}: every angle is invalid")
        visits: list[Visit] = []
        # the frames stream, three stages on three threads: a worker decodes visits i + 1 and i + 2's
        # files, a second one detects the sample in visit i's averaged frame, while this thread
        # measures visit i - 1's window (OpenCV, LibRaw and numpy's kernels release the GIL); at most
        # four visits' frames are held at once. Each visit's window and statistics are the same as
        # in one thread.
        pending: tuple[Sequence[FrameRecord], Any, int, Future[tuple[np.ndarray, str]] | None] | None = None

        def finish() -> None:
            """Measure the pending visit (its detection done by now or waited for)."""
            g, avg, i, job = pending
            found = detected.pop(i, None) if job is None else job.result()
            visits.append(_measure_visit(g, avg, cfg, geometry, outline, excluded, found))

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="detect") as finder:
            for i, g in enumerate(groups):
                for nxt in range(i + 1, i + 1 + DECODE_AHEAD):
                    fetch(nxt)
                avg = cache.pop(i, None)
                if avg is None:
                    job = ahead.pop(i, None)
                    decoded = job.result() if job is not None else excluded.decode(g, cfg)
                    loaded = excluded.accept(decoded, cfg) if g[0].step not in excluded.reasons else []
                    del decoded
                    if not loaded:
                        if pending is not None:
                            finish()
                            pending = None
                        visits.append(_excluded_visit(g, excluded.reasons.get(g[0].step, [])))
                        continue
                    avg = _average(loaded, dark_rate, g[0], cfg)
                    del loaded
                found = None
                if i not in detected and _detects(g, cfg, geometry, outline):
                    assert outline is not None  # _detects
                    view = float(geometry.view_deg(float(np.mean([r.angle for r in g]))))
                    box = expected_box(outline, view, avg.radiance.shape)  # the same region, found faster
                    found = finder.submit(detect_sample, avg.radiance, wc.min_pixels, box)
                if pending is not None:
                    finish()
                pending = (g, avg, i, found)
                del avg
            if pending is not None:
                finish()
                pending = None
    finally:
        pool.shutdown(cancel_futures=True)
    # eqs. W2-W3 of analysis.window: each window's texture-sampling correction against the
    # reference's; the window's width follows the camera's view of the sample (theta - alpha)
    views = [float(geometry.view_deg(v.measured_deg)) for v in visits]
    sampled = add_texture_sampling(
        [v.stats for v in visits], views, float(geometry.view_deg(cfg.reference_angle_deg))
    )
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


def combine_visits(
    visits: Sequence[Visit], drift: Drift, cfg: AnalysisConfig, geometry: RigGeometry = COLOCATED
) -> list[Measurement]:
    """Step 5: drift-corrected visits of one commanded angle combined, then normalised; each
    measurement's (theta_i, theta_r, phi_r) from its measured stage angle and the geometry."""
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
        measured = float(np.mean([v.measured_deg for v in use]))
        ti, tr, phi = (float(a) for a in geometry.angles(float(np.clip(measured, -90.0, 90.0))))
        rows.append(
            Measurement(
                angle_deg=float(angle),
                measured_deg=measured,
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
                theta_i=ti,
                theta_r=tr,
                phi_r=phi,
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


def _fit(config: AnalysisConfig, good: Sequence[Measurement]) -> dict[str, FitResult]:
    """Step 6: the requested models fitted to the valid measurements, with the configured error
    model (`[analysis.fit] error_model`, analysis.fitting.misfit): "auto" (default) keeps the
    measured errors where a model passes the chi^2 test at GOF_LEVEL and estimates the misfit term
    where it is rejected; "misfit" estimates it for every model. Both give each fit its error
    model and the likelihood's AIC/BIC, by which the report then ranks."""
    from analysis.fitting import fit_models

    fc = config.fit
    data = (
        [m.normalized for m in good],
        [m.stderr for m in good],
        [m.theta_i for m in good],
        [m.theta_r for m in good],
        [m.phi_r for m in good],
    )
    options = dict(
        tolerance=fc.tolerance,
        max_evaluations=fc.max_evaluations,
        multistart=fc.multistart,
        correlation_limit=fc.correlation_limit,
    )
    if fc.error_model == "measured":
        return fit_models(config.models, *data, fixed=config.fixed_parameters(), **options)
    from analysis.fitting import misfit
    from analysis.fitting.regime import regime_warnings

    auto = fc.error_model == "auto"
    fit_all = misfit.fit_models_with_auto_error_model if auto else misfit.fit_models_with_misfit
    done = fit_all(config.models, *data, fixed=config.fixed_parameters(), **options)
    fits = {
        name: dataclasses.replace(mf.fit, aic=mf.aic, bic=mf.bic, error_model=mf.error_model.to_dict())
        if mf.ok
        else mf.fit
        for name, mf in done.items()
    }
    regime_warnings(fits)
    return fits


def _warn_dark_codes(visits: Sequence[Visit], records: Sequence[FrameRecord], config: AnalysisConfig,
                     warnings: list[str]) -> None:
    """Warn where a valid 8-bit window sits below the code from which the assumed curve's inverse
    is trusted (analysis.radiometry.assumed.DARK_CODE); the level is the visit's radiance times
    its frames' exposure and gain (the signal the codes encoded)."""
    if config.response not in ("srgb", "gamma", "linear"):
        return
    first: dict[int, FrameRecord] = {}
    for r in records:
        if r.kind == "light" and str(r.meta.get("pixel_format", "")) == "srgb8":
            first.setdefault(r.step, r)
    if not first:
        return
    from analysis.radiometry.assumed import dark_code_warning, window_code

    codes: dict[float, float] = {}
    for v in visits:
        r = first.get(v.step)
        if r is None or v.kind != "light" or not v.stats.valid:
            continue
        z = window_code(float(v.mean) * r.exposure_s * r.gain, config.response, config.gamma)
        if z is not None:  # an angle visited twice (return sweep, reference): its darker window
            a = float(v.angle_deg)
            codes[a] = min(codes.get(a, math.inf), z)
    line = dark_code_warning(codes)
    if line is not None:
        warnings.append(line)


def analyze(
    frames: Sequence[FrameRecord | Mapping[str, Any]],
    config: AnalysisConfig,
    session_info: Mapping[str, Any],
    ground_truth: Mapping[str, Any] | None = None,
    *,
    geometry: RigGeometry = COLOCATED,
    roughness_map: Mapping[str, Any] | None = None,
    decoded: dict[str, LinearFrame] | None = None,
) -> AnalysisResult:
    """Run the whole analysis (module docstring) and return its data; nothing is written (use
    `analysis.report.write_report`). session_info: id, created, status, config summary, rig, and
    optional `warnings` (strings) and `frames` (commanded/measured angles) from the reader.
    geometry: where light and camera were (the session's [geometry]). roughness_map: optional
    per-pixel map (`{"summary": map_summary.json dict, "files": {key: path}}`, e.g. from
    `analysis.maps.session.map_records`; or `{"model", "error"}`), carried to the report;
    `gonio analyze --map` passes only a map that failed at its start here, fits the map beside
    this call and sets it in the result afterwards (`dataclasses.replace`).
    decoded: frames the map decoded already (`measure_visits`)."""
    t0 = time.perf_counter()
    if config.models:  # only where something will be fitted
        preload_fitting(config.fit.error_model)  # overlaps the frames; joined by the import in _fit
    warnings: list[str] = [str(w) for w in session_info.get("warnings", [])]
    records = _as_records(frames)
    visits, outline = measure_visits(records, config, warnings, geometry, decoded)
    _warn_dark_codes(visits, records, config, warnings)
    drift = estimate_drift(visits, config, warnings)
    rows = combine_visits(visits, drift, config, geometry)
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
        fits = _fit(config, good)
    else:
        warnings.append(f"only {len(good)} valid angle(s): nothing fitted")
    propagation = None
    if fits and str(config.response).startswith("file:"):  # the response's own error (eqs. P1-P3)
        from analysis.radiometry.propagate import propagate_response

        fits, propagation = propagate_response(records, visits, rows, good, fits, config)
    for name, r in fits.items():
        warnings.extend(f"{name}: {w}" for w in r.warnings)
    from analysis.fitting import rank_by_aic

    ranking = rank_by_aic(fits)
    return AnalysisResult(
        config=config,
        session_info=session_info,
        ground_truth=ground_truth,
        visits=visits,
        measurements=rows,
        fits=fits,
        ranking=ranking,
        best_model=ranking[0][0] if ranking else None,
        drift=drift,
        outline=outline,
        warnings=warnings,
        geometry=geometry,
        roughness_map=roughness_map,
        records=list(records),
        response_propagation=propagation,
        seconds=time.perf_counter() - t0,
    )
