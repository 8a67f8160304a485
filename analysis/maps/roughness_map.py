"""Per-pixel roughness maps: register, block, fit every pixel in blocks on threads, write the outputs.

`roughness_map(frames_by_angle, model)` takes plain data (no rig, sim or acquisition types):

- frames_by_angle: a mapping {angle_deg: image} or a sequence of (angle_deg, image) pairs; each
  image a 2-D array of *linear* radiance (dark-subtracted, divided by exposure and gain; any unit,
  the same for all frames), the sample brighter than the background. Several frames of one angle
  should be averaged by the caller. With `registered=True` the images are already in sample
  coordinates (all the same shape) and are used as they are.
- model: "vh-rough" (fits slope m) or "fresnel-rough" / "corrected-bk" (fits m and n);
- geometry: where light and camera are (`analysis.models.RigGeometry`, the session's `[geometry]`;
  default co-located). The keys of frames_by_angle are stage angles; every frame's measurement
  angles (θi, θr, φr) come from `RigGeometry.angles` (`analysis.models.measurement_angles`, the
  one implementation the window fit and the simulator use) and the sample's foreshortening from
  `RigGeometry.view_deg` (the angle between the sample normal and the camera).

Per pixel (or block × block tile) and angle j the fit uses y_j = ln I_j + V(Î_j)/(2 Î_j²) with
weights w_j = Î_j² / V(Î_j) (`analysis.maps.noise`, Eqs. N1-N2): V(I) = σ0² + g I is a noise
model with the floor (read noise, quantisation, dark) and the shot noise, estimated from the
per-angle residual scatter of the registered stack itself (a pilot fit on strided pixels), and Î
is the stack smoothed over `smooth` × `smooth` pixels, not the pixel's own noisy value (which
biases low-signal angles upward). Angles whose registered mean signal is below `snr_min` × its
per-pixel noise are left out of the per-pixel fit and of the region-mean fit (summary
`angles_cut`, with the reason; `angle_snr` per angle; `noise_model`), as are entries whose Î is
below snr_min √V(Î) (`entries_cut_fraction`); entries that are not finite (masked: saturated) or
≤ 0 inside the kept ones get w = 0. The σ of every pixel is then scaled by one factor per parameter
from the map's own second differences (`analysis.maps.calibrate`, Eqs. C1-C3: the resampled
texture's error, which no pixel's residuals show; summary `sigma_calibration`). Solvers:
`solve_vh` (closed form) and `solve_corrected_bk` (VarPro in n), on blocks of about chunk × chunk
pixels so that the solvers' work memory stays bounded by the block (the smoothed stack travels with
the stack; the weights are computed per block). scheduler None or "threads": strips of rows on a
thread pool of one thread per core (the compiled kernels release the GIL); "sync": the same strips
in the calling thread; "processes": (J, chunk, chunk) blocks through `dask.array.map_blocks` on
dask's multiprocessing scheduler; anything else: the address of a `dask.distributed` scheduler
(imported lazily, optional dependency `goniorig[distributed]`). dask is imported for those two
only (its import and graph cost ~0.4 s of a local 2 MP map and gave nothing the pool does not).

Known limit: with n free the median of the per-pixel slope sits ~0.3 % below the truth at
sandpaper-like signal levels, because n is almost undetermined per pixel (σ_n ~ 1); that is the
estimator's own (measured on exact-model data with Gaussian noise), not the weights'. With n held
fixed the median is unbiased.

Invalid pixels (fewer usable angles than parameters) carry slope 0, σ = inf and valid = False in
every output: no NaN is ever written. Outputs (when out_dir is given), see `MAP_FILES`.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis.maps.calibrate import calibrate_rows
from analysis.maps.design import BK_MODELS, Design, build_design
from analysis.maps.noise import NoiseModel, estimate_noise, smooth_stack
from analysis.maps.register import SampleBox, block_mean, detect_boxes, inset_fraction, register
from analysis.maps.scratch import buffer
from analysis.maps.solve_corrected_bk import fit_corrected_bk
from analysis.maps.solve_vh import fit_vh, slope_from_beta
from analysis.maps.stop import check_stop
from analysis.models.geometry import COLOCATED, RigGeometry

# File names written into out_dir (n maps only for models that fit n).
MAP_FILES = {
    "slope": "map_slope.tif",
    "slope_sigma": "map_slope_sigma.tif",
    "n": "map_n.tif",
    "n_sigma": "map_n_sigma.tif",
    "valid": "map_valid.tif",
    "slope_png": "map_slope.png",
    "n_png": "map_n.png",
    "summary": "map_summary.json",
}

# Rows of a fitted block: slope, σ_slope, n, σ_n, valid, at_bound, χ², angles used.
_ROWS = 8


@dataclass
class MapResult:
    """A fitted roughness map (arrays (rows, cols) in sample coordinates, row 0 = top of the sample).

    slope: RMS slope m = σ/T [1]; slope_sigma its 1-σ uncertainty (inf where undetermined);
    n, n_sigma: refractive index map (None for models without n); valid: pixel fitted;
    at_bound: a parameter ended on its bound; chi2: weighted residual; n_used: angles used;
    summary: statistics over valid pixels and the single-window fit of the same data;
    u, v: sample coordinates in [0, 1] (fraction of width from the left edge at 0 deg, of height
    from the top) of the map's column and row centres;
    files: what was written; timings: seconds per stage (wall; *_cpu_s: CPU of the threads doing
    the stage, the fit's pool included, not of other work in the process such as a window analysis
    running beside the map; a "processes" or dask.distributed fit counts the calling thread only)."""

    model: str
    angles_deg: np.ndarray
    block: int
    slope: np.ndarray
    slope_sigma: np.ndarray
    n: np.ndarray | None
    n_sigma: np.ndarray | None
    valid: np.ndarray
    at_bound: np.ndarray
    chi2: np.ndarray
    n_used: np.ndarray
    summary: dict[str, Any]
    u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    v: np.ndarray = field(default_factory=lambda: np.zeros(0))
    boxes: list[SampleBox] = field(default_factory=list)
    files: dict[str, Path] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def _pairs(frames_by_angle: Mapping[float, np.ndarray] | Sequence[tuple[float, np.ndarray]]) -> list:
    items = list(frames_by_angle.items()) if isinstance(frames_by_angle, Mapping) else list(frames_by_angle)
    if not items:
        raise ValueError("roughness_map: no frames")
    out = []
    for k, item in enumerate(items):
        try:
            angle, image = item
        except (TypeError, ValueError) as exc:
            raise ValueError(f"roughness_map: frame {k} is not an (angle_deg, image) pair") from exc
        img = np.asarray(image)
        if img.ndim == 3:
            img = img.mean(axis=2)
        if img.ndim != 2 or img.size == 0:
            raise ValueError(f"roughness_map: frame at {angle} deg is not a 2-D image (shape {img.shape})")
        out.append((float(angle), img))
    return out


# Pixels per solver call inside a block: (angles x pixels) float64 work arrays of ~2.4 MB. With the
# element-wise passes compiled, 16384 took ~5 % less CPU than 4096 at 2 MP (two interleaved runs
# each, noisy) and a quarter of the per-call Python overhead.
_SUB = 16384


def fit_stack(
    stack: np.ndarray,
    design: Design,
    slope_bounds: tuple[float, float] = (0.01, 10.0),
    n_bounds: tuple[float, float] | None = None,
    fixed_n: float | None = None,
    var_log: np.ndarray | None = None,
    smooth: np.ndarray | None = None,
    noise: NoiseModel | None = None,
    snr_min: float = 5.0,
) -> np.ndarray:
    """Fit a (J, rows, cols) stack of linear intensities (NaN / ≤ 0 = masked) pixel by pixel.

    fixed_n: hold n at this value (models with n): the fit is then log-linear like V-H, with the
    offset L_j(fixed_n), closed form. var_log: Var(ln I) per entry (same shape; inf = left out),
    from `analysis.maps.noise.log_variance`: weights 1/var_log and ln I + var_log / 2 (Eq. N2);
    None: weights from the pixel's own value (w = I, then one reweighting pass for vh-rough),
    right for noiseless or high-signal data only. smooth + noise: var_log computed here, per slice
    of pixels, from the smoothed stack (same shape) with `analysis.maps.noise.log_variance`
    (entries below snr_min √V left out). Returns (_ROWS, rows, cols) float64: slope,
    σ_slope, n, σ_n, valid, at_bound, χ², angles used."""
    j, ny, nx = stack.shape
    flat = stack.reshape(j, ny * nx)
    vflat = None if var_log is None else np.asarray(var_log).reshape(j, ny * nx)
    sflat = None if smooth is None or noise is None else np.asarray(smooth).reshape(j, ny * nx)
    out = np.zeros((_ROWS, ny * nx))
    for s in range(0, ny * nx, _SUB):
        sl = slice(s, s + _SUB)
        out[:, sl] = _fit_pixels(
            flat[:, sl],
            design,
            slope_bounds,
            n_bounds,
            fixed_n,
            None if vflat is None else vflat[:, sl],
            None if sflat is None else sflat[:, sl],
            noise,
            snr_min,
        )
    return out.reshape(_ROWS, ny, nx)


def _fit_pixels(
    flat: np.ndarray,
    design: Design,
    slope_bounds: tuple[float, float],
    n_bounds: tuple[float, float] | None,
    fixed_n: float | None,
    var_log: np.ndarray | None = None,
    smooth: np.ndarray | None = None,
    noise: NoiseModel | None = None,
    snr_min: float = 5.0,
) -> np.ndarray:
    """fit_stack on a (J, P) slice of pixels; returns (_ROWS, P)."""
    p = flat.shape[1]
    modelled = var_log is not None or (smooth is not None and noise is not None)
    # n free with the noise model: the weights below in one compiled pass (the n-free solver loads
    # the compiled kernels anyway; vh-rough and fixed n keep their numpy path)
    fused = smooth is not None and noise is not None and design.table is not None and fixed_n is None
    vals = None if fused else flat.astype(np.float64)
    if fused:
        from analysis.maps.kernels_compiled import kernels

        w, log_i, corr = (buffer(name, flat.shape) for name in ("w", "log_i", "corr"))
        gain, floor = float(noise.gain), float(noise.floor_var)
        kernels().entry_weights(flat, smooth, gain, floor, snr_min * snr_min, w, log_i, corr)
        np.log(log_i, out=log_i)  # ln I (ln 1 = 0 where left out) + Var(ln I) / 2, Eq. N2
        log_i += corr
    elif smooth is not None and noise is not None:
        # Eq. (N2) from the smoothed intensity, fused (each (J, P) temporary costs a pass)
        sm = smooth.astype(np.float64)
        with np.errstate(invalid="ignore"):
            ok = sm > 0  # False for NaN
        np.copyto(sm, 1.0, where=~ok)
        var = sm * noise.gain
        var += noise.floor_var
        s2 = sm * sm
        ok &= s2 >= (snr_min * snr_min) * var
        with np.errstate(invalid="ignore"):
            ok &= vals > 0
        w = np.divide(s2, var, out=s2)  # 1 / Var(ln I)
        w[~ok] = 0.0
        log_i = np.log(np.where(ok, vals, 1.0))
        var /= sm
        var /= sm
        var *= 0.5
        var[~ok] = 0.0
        log_i += var
    elif var_log is not None:
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(vals) & (vals > 0)
        vl = var_log.astype(np.float64)
        ok &= np.isfinite(vl)
        safe = np.where(ok, vl, 1.0)
        w = np.where(ok, 1.0 / safe, 0.0)
        log_i = np.log(np.where(ok, vals, 1.0))
        log_i += 0.5 * np.where(ok, safe, 0.0)
    else:
        ok = np.isfinite(vals) & (vals > 0)
        w = np.where(ok, vals, 0.0)
        log_i = np.log(np.where(ok, vals, 1.0))
    if not fused:  # the compiled pass divides by the peak itself
        peak = w.max(axis=0)
        w /= np.where(peak > 0, peak, 1.0)
    out = np.zeros((_ROWS, p))
    if design.table is None:
        fit = fit_vh(log_i, w, design.t, design.offset, slope_bounds, reweight=not modelled)
        n = sn = np.zeros(p)
    elif fixed_n is not None:
        offset = design.table(np.array([float(fixed_n)]))[0][:, 0]
        fit = fit_vh(log_i, w, design.t, offset, slope_bounds, reweight=not modelled)
        n, sn = np.full(p, float(fixed_n)), np.zeros(p)
    else:
        fit = fit_corrected_bk(log_i, w, design.t, design.table, slope_bounds, n_bounds, masked=fused)
        n, sn = fit.n, fit.sigma_n
    m, sm = slope_from_beta(fit.beta, fit.sigma_beta)
    v = fit.valid
    out[0] = np.where(v, m, 0.0)
    out[1] = np.where(v, sm, np.inf)
    out[2] = np.where(v, n, 0.0)
    out[3] = np.where(v, sn, np.inf)
    out[4] = v
    out[5] = fit.at_bound
    out[6] = np.where(v, fit.chi2, 0.0)
    out[7] = fit.n_used
    return out


def _fit_block(stack: np.ndarray, smooth: np.ndarray, design: Design, **kw: Any) -> np.ndarray:
    """fit_stack of one dask block (the stack and its smoothed copy side by side; "processes" and
    dask.distributed only)."""
    return fit_stack(stack, design, smooth=smooth, **kw)


def _compute(
    stack: np.ndarray,
    smooth: np.ndarray,
    design: Design,
    scheduler: str | None,
    chunk: int,
    angles: np.ndarray | None = None,
    pool_cpu: list[float] | None = None,
    stop: threading.Event | None = None,
    **kw: Any,
) -> np.ndarray:
    """fit_stack over blocks of pixels of the frames `angles` (indices; None: all); pool_cpu
    receives the CPU seconds of each strip run on a worker thread of the local pool; stop: when
    set, the local strips raise `analysis.maps.stop.MapStopped` (checked before each strip). scheduler
    None / "threads": strips of rows on a thread pool with one thread per core (the solvers'
    compiled kernels release the GIL), "sync": the strips in the calling thread; "processes" or a
    dask.distributed address: (J, chunk, chunk) blocks with dask. Every pixel's fit is its own, so
    the partition does not change the answers."""
    local_pool = {None: True, "threads": True, "sync": False, "synchronous": False, "single-threaded": False}
    if scheduler in local_pool:
        return _compute_strips(
            stack, smooth, design, local_pool[scheduler], chunk, angles, pool_cpu, stop, **kw
        )
    if angles is not None:
        stack, smooth = stack[angles], smooth[angles]
    import dask.array as da

    chunks = (stack.shape[0], chunk, chunk)
    # name=False: a random key instead of hashing the whole stack (0.2 s of one core at 2 MP)
    arr = da.from_array(stack, chunks=chunks, name=False)
    var = da.from_array(smooth, chunks=chunks, name=False)
    res = da.map_blocks(
        _fit_block,
        arr,
        var,
        design,
        dtype=np.float64,
        chunks=((_ROWS,), arr.chunks[1], arr.chunks[2]),
        **kw,
    )
    if scheduler == "processes":
        # the scheduler function itself: a name makes dask import dask.distributed to look for a
        # client (0.4 s of a cold command), which a local run does not need
        from dask.multiprocessing import get

        return np.asarray(res.compute(scheduler=get))
    try:
        from distributed import Client
    except ImportError as exc:
        raise ValueError(
            f"--scheduler {scheduler}: dask.distributed is not installed (goniorig[distributed])"
        ) from exc
    try:
        client = Client(scheduler, timeout="10s", set_as_default=False)
    except OSError as exc:
        raise OSError(f"--scheduler {scheduler}: cannot reach the dask scheduler ({exc})") from exc
    try:
        return np.asarray(client.compute(res).result())
    finally:
        client.close()


def _compute_strips(
    stack: np.ndarray,
    smooth: np.ndarray,
    design: Design,
    threads: bool,
    chunk: int,
    angles: np.ndarray | None = None,
    pool_cpu: list[float] | None = None,
    stop: threading.Event | None = None,
    **kw: Any,
) -> np.ndarray:
    """fit_stack over strips of rows (about min(chunk², _SUB) pixels each; a strip of a C-ordered stack is a
    view that reshapes to (J, pixels) without a copy; with `angles` each strip's frames are
    gathered in its own task instead of copying the whole stack first), on a thread pool of one
    thread per core (threads) or in this thread; each strip first raises MapStopped when `stop` is
    set, and the queued strips are cancelled on any error. Replaces dask's threaded scheduler, whose import
    (~0.4 s) and graph cost more than they gave here."""
    _, ny, nx = stack.shape
    # at most one solver slice (_SUB pixels) per strip: the last strips of the pool then leave a
    # core idle for ~30 ms of a 2 MP fit instead of ~0.1 s (chunk^2 = 65536 pixels a strip)
    rows = max(1, min(ny, min(chunk * chunk, _SUB) // max(nx, 1)))
    edges = list(range(0, ny, rows))
    out = np.empty((_ROWS, ny, nx))
    pick: np.ndarray | slice | None = angles
    if angles is not None and len(angles) and np.all(np.diff(angles) == 1):
        pick = slice(int(angles[0]), int(angles[-1]) + 1)  # a run of frames: views, not copies

    def one(r0: int) -> float:
        check_stop(stop)
        c0 = time.thread_time()
        r1 = min(r0 + rows, ny)
        part, sm = stack[:, r0:r1], smooth[:, r0:r1]
        if pick is not None:
            part, sm = part[pick], sm[pick]
        out[:, r0:r1] = fit_stack(part, design, smooth=sm, **kw)
        return time.thread_time() - c0

    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if not threads or workers <= 1 or len(edges) <= 1:
        for r0 in edges:
            one(r0)
        return out
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=min(workers, len(edges)), thread_name_prefix="map-strip")
    try:
        for f in [pool.submit(one, r0) for r0 in edges]:
            cpu = f.result()
            if pool_cpu is not None:
                pool_cpu.append(cpu)
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)  # waits for the strips already running only
        raise
    pool.shutdown(wait=True)
    return out


def _timed(fn: Any, *args: Any) -> tuple[Any, float, float]:
    """(fn(*args), its wall seconds, its thread's CPU seconds)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    out = fn(*args)
    return out, time.perf_counter() - t0, time.thread_time() - c0


def _finite(obj: Any) -> Any:
    """JSON-ready copy: non-finite floats (an undetermined σ is inf) become null."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj


def _stats(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"count": 0}
    q25, med, q75 = np.percentile(values, [25, 50, 75])
    return {
        "count": int(values.size),
        "median": float(med),
        "q25": float(q25),
        "q75": float(q75),
        "iqr": float(q75 - q25),
        "mean": float(values.mean()),
        "sd": float(values.std(ddof=1)) if values.size > 1 else 0.0,
    }


# Spatial grid of the block medians (summary `slope.block_medians`): the map median's standard
# error from their spread counts the spatial correlation of neighbouring pixels.
BLOCK_GRID = 4


def _block_medians(values: np.ndarray, valid: np.ndarray, grid: int = BLOCK_GRID) -> list[float]:
    """Medians of the valid pixels in each cell of a grid x grid partition of the map (cells
    without a valid pixel are left out)."""
    rows = np.linspace(0, values.shape[0], grid + 1).round().astype(int)
    cols = np.linspace(0, values.shape[1], grid + 1).round().astype(int)
    out = []
    for i in range(grid):
        for j in range(grid):
            cell = values[rows[i] : rows[i + 1], cols[j] : cols[j + 1]]
            ok = valid[rows[i] : rows[i + 1], cols[j] : cols[j + 1]]
            if ok.any():
                out.append(float(np.median(cell[ok])))
    return out


def _window_curve(stack: np.ndarray | Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
    """Mean over the pixels finite (not masked) at every angle of a stack (or a list of frames):
    what one window covering the map would see. Values ≤ 0 are kept: dropping them would bias the
    mean of a low-signal angle up."""
    sums = np.array([float(np.sum(frame, dtype=np.float64)) for frame in stack])
    if np.all(np.isfinite(sums)):  # nothing masked (the common case): no gather of every frame
        return sums / stack[0].size, int(stack[0].size)
    ok = np.ones(stack[0].shape, dtype=bool)
    for frame in stack:
        ok &= np.isfinite(frame)
    if not ok.any():
        ok = np.ones(stack[0].shape, dtype=bool)
    return np.array([float(np.mean(frame[ok], dtype=np.float64)) for frame in stack]), int(ok.sum())


def _window_part(
    fitted: np.ndarray | Sequence[np.ndarray],
    design: Design,
    noise: NoiseModel,
    snr_min: float,
    slope_bounds: tuple[float, float],
    n_bounds: tuple[float, float],
    fixed_n: float | None,
    fits_n: bool,
) -> tuple[np.ndarray, dict[str, Any] | None]:
    """The single-window fit of the region-mean curve of the fitted frames (its variance from the
    noise model over the pixels averaged) and the estimator's own median bias at that fit, which
    centres the shape factor of the calibration (Eq. C3): (window row (_ROWS,), bias)."""
    curve, count = _window_curve(fitted)
    with np.errstate(divide="ignore", invalid="ignore"):
        win_var = np.where(curve > 0, noise.var(curve) / np.where(curve > 0, curve, 1.0) ** 2 / count, np.inf)
    win = fit_stack(curve[:, None, None], design, slope_bounds, n_bounds, fixed_n, win_var[:, None, None])
    win = win[:, 0, 0]
    bias = _estimator_bias(curve, win, design, noise, snr_min, slope_bounds, n_bounds, fixed_n, fits_n)
    return win, bias


def _reasons(usable: np.ndarray, keep: np.ndarray) -> list[str]:
    """Why an angle is not among the fitted ones before the SNR cut ('' = kept)."""
    edge = "the model is zero or not finite at this angle (edge-on)"
    return [
        "" if k else (edge if not u else "sample not found in the frame")
        for u, k in zip(usable, keep, strict=True)
    ]


# Simulated pixels of the estimator-bias check (summary `estimator_bias`).
_BIAS_PIXELS = 2048


def _estimator_bias(
    curve: np.ndarray,
    win: np.ndarray,
    design: Design,
    noise: NoiseModel,
    snr_min: float,
    slope_bounds: tuple[float, float],
    n_bounds: tuple[float, float],
    fixed_n: float | None,
    fits_n: bool,
) -> dict[str, Any] | None:
    """Median of the per-pixel estimates minus the truth on simulated pixels: the model at the
    region-mean fit (m_w, n_w), scaled to the region-mean curve, plus Gaussian noise of the
    measured noise model, through the same solver and weights (a fixed seed; no texture). It shows
    how far a map median sits from a window fit when nothing but the per-pixel noise differs."""
    if not win[4] > 0.5:
        return None
    m_w, n_w = float(win[0]), float(win[2]) if fits_n else 0.0
    beta = 0.25 / m_w**2
    if design.table is None:
        shape = design.offset - beta * design.t
    else:
        shape = (
            design.table(np.array([n_w if fixed_n is None else float(fixed_n)]))[0][:, 0] - beta * design.t
        )
    ok = curve > 0
    if not ok.any():
        return None
    a = float(np.log(np.sum(curve[ok])) - np.log(np.sum(np.exp(shape[ok]))))
    ideal = np.exp(a + shape)
    rng = np.random.default_rng(0)
    sim = (
        ideal[:, None] + rng.standard_normal((ideal.size, _BIAS_PIXELS)) * np.sqrt(noise.var(ideal))[:, None]
    )
    smooth = np.broadcast_to(ideal[:, None], sim.shape)
    rows = fit_stack(
        sim[:, None, :],
        design,
        slope_bounds,
        n_bounds,
        fixed_n,
        smooth=smooth[:, None, :],
        noise=noise,
        snr_min=snr_min,
    )[:, 0, :]
    good = rows[4] > 0.5
    if not good.any():
        return None
    out: dict[str, Any] = {
        "pixels": _BIAS_PIXELS,
        "truth_slope": m_w,
        "slope": float(np.median(rows[0][good]) - m_w),
        "slope_rel": float(np.median(rows[0][good]) / m_w - 1.0),
        "method": "median of per-pixel fits of the region-mean model plus the noise model's Gaussian noise",
    }
    if fits_n and fixed_n is None:
        out.update({"truth_n": n_w, "n": float(np.median(rows[2][good]) - n_w)})
    return out


def _design(
    model: str, stage_deg: np.ndarray, geometry: RigGeometry, n_bounds: tuple[float, float]
) -> Design:
    """The per-angle terms of MODEL at the measurement angles (θi, θr, φr) of the stage angles
    (`RigGeometry.angles`); the design's angles_deg stay the stage angles (summary, outputs)."""
    if geometry.colocated:
        design = build_design(model, np.abs(stage_deg), None, 180.0, n_bounds)
    else:
        ti, tr, pr = geometry.angles(stage_deg)
        design = build_design(model, ti, tr, pr, n_bounds)
    return replace(design, angles_deg=np.asarray(stage_deg, dtype=np.float64))


def _restrict(design: Design, keep: np.ndarray) -> Design:
    """The design of the angles keep (bool mask)."""
    table = None
    if design.table is not None:
        from analysis.maps.solve_corrected_bk import FresnelTable

        table = FresnelTable(design.table.n_grid, design.table.values[:, keep])
    return Design(
        design.model,
        design.angles_deg[keep],
        design.usable[keep],
        design.t[keep],
        design.offset[keep],
        table,
        design.structure_error,
    )


def roughness_map(
    frames_by_angle: Mapping[float, np.ndarray] | Sequence[tuple[float, np.ndarray]],
    model: str,
    block: int = 1,
    scheduler: str | None = None,
    out_dir: Path | None = None,
    *,
    registered: bool = False,
    boxes: Sequence[SampleBox | None] | None = None,
    masks: Sequence[np.ndarray | None] | None = None,
    saturation: float | None = None,
    shape: tuple[int, int] | None = None,
    margin_px: float = 2.0,
    slope_bounds: tuple[float, float] = (0.01, 10.0),
    n_bounds: tuple[float, float] = (1.0001, 3.0),
    geometry: RigGeometry | None = None,
    fixed_n: float | None = None,
    chunk: int = 256,
    snr_min: float = 5.0,
    smooth: int = 5,
    stop: threading.Event | None = None,
) -> MapResult:
    """Fit MODEL at every pixel (or block × block tile) of the sample (module docstring).

    boxes: per frame a SampleBox (None: frame unusable) instead of detecting them; masks: per frame
    a bool array of bad pixels (True), e.g. saturated; saturation: pixels ≥ this value are masked;
    shape: (rows, cols) of the sample grid before blocking (default: the largest box, in pixels);
    margin_px: image pixels kept away from the sample edge at the narrowest angle;
    geometry: the rig (module docstring; None: co-located);
    fixed_n: hold the refractive index at this value (models with n; its σ_n is 0 then);
    snr_min: angles whose registered mean signal is below snr_min × its per-pixel noise are left
    out (summary `angles_cut`, with the reason); smooth: box size [sample pixels, after blocking]
    of the smoothed intensity that the weights are computed from (`analysis.maps.noise`);
    stop: an event that, once set, makes the map raise MapStopped at its next check (after each
    stage, before each strip of a local fit and before each file), so that a failed caller can
    end it within about one strip and no file is written after the stop."""
    timings: dict[str, float] = {}
    t0, c0 = time.perf_counter(), time.thread_time()
    pairs = _pairs(frames_by_angle)
    angles = np.array([a for a, _ in pairs])
    images = [im for _, im in pairs]
    if masks is not None and len(masks) != len(images):
        raise ValueError(f"roughness_map: {len(masks)} masks for {len(images)} frames")
    bad = [None if masks is None else masks[k] for k in range(len(images))]
    if saturation is not None:
        bad = [
            (im >= saturation) | (b if b is not None else False) for im, b in zip(images, bad, strict=True)
        ]
    geo = geometry or COLOCATED
    design = _design(model, angles, geo, n_bounds)
    if fixed_n is not None and design.table is not None and not n_bounds[0] <= fixed_n <= n_bounds[1]:
        raise ValueError(f"fixed n = {fixed_n} lies outside the tabulated range {n_bounds}")
    keep = design.usable.copy()
    used_boxes: list[SampleBox] = []
    if registered:
        shapes = {im.shape for im in images}
        if len(shapes) != 1:
            raise ValueError(f"roughness_map: registered frames differ in shape {sorted(shapes)}")
        stack = np.stack([np.asarray(im, dtype=np.float32) for im in images])
        for k, b in enumerate(bad):
            if b is not None:
                stack[k][np.asarray(b, dtype=bool)] = np.nan
    else:
        found = list(boxes) if boxes is not None else detect_boxes(images, geo.view_deg(angles).tolist())
        if len(found) != len(images):
            raise ValueError(f"roughness_map: {len(found)} boxes for {len(images)} frames")
        keep &= np.array([b is not None and b.width >= 1.0 and b.height >= 1.0 for b in found])
        if not keep.any():
            raise ValueError("roughness_map: the sample was found in no usable frame")
        used_boxes = [b for b, k in zip(found, keep, strict=True) if k]
        if shape is None:
            shape = (
                max(1, round(max(b.height for b in used_boxes))),
                max(1, round(max(b.width for b in used_boxes))),
            )
        inset = inset_fraction(used_boxes, margin_px)
        sel = np.flatnonzero(keep)
        # the kept frames only (what the fit uses): no copy of the whole stack for the others
        stack = register([images[k] for k in sel], used_boxes, shape, inset, [bad[k] for k in sel])
    check_stop(stop)
    timings["register_s"] = time.perf_counter() - t0
    timings["register_cpu_s"] = time.thread_time() - c0
    iu, iv = (0.0, 0.0) if registered else inset
    nv0, nu0 = stack.shape[1:]
    u = iu + (np.arange(nu0) + 0.5) / nu0 * (1.0 - 2.0 * iu)
    v = iv + (np.arange(nv0) + 0.5) / nv0 * (1.0 - 2.0 * iv)
    u = block_mean(u[None, None, :], block)[0, 0].astype(np.float64)
    v = block_mean(v[None, :, None], block)[0, :, 0].astype(np.float64)
    cut: list[dict[str, Any]] = [
        {"angle_deg": float(design.angles_deg[k]), "snr": None, "reason": reason}
        for k, reason in enumerate(_reasons(design.usable, keep))
        if reason
    ]
    if registered and not keep.all():
        stack = stack[keep]
    stack = block_mean(stack, block)
    sub = _restrict(design, keep)
    t1, c1 = time.perf_counter(), time.thread_time()
    smoothed = smooth_stack(stack, smooth)
    pilot_n = np.array([1.5 if fixed_n is None else float(fixed_n)])
    pilot_offset = sub.offset if sub.table is None else sub.table(pilot_n)[0][:, 0]
    noise = estimate_noise(stack, smoothed, sub.t, pilot_offset, smooth, snr_min)
    snr = noise.snr(noise.mean_signal)
    good = snr >= snr_min
    for k in np.flatnonzero(~good):
        cut.append(
            {
                "angle_deg": float(sub.angles_deg[k]),
                "snr": float(snr[k]),
                "reason": f"registered mean signal {noise.mean_signal[k]:.3g} is below {snr_min:g} x its "
                f"per-pixel noise {np.sqrt(noise.var(noise.mean_signal[k])):.3g} (SNR {snr[k]:.2f})",
            }
        )
    cut.sort(key=lambda c: c["angle_deg"])
    need = 3 if design.table is not None and fixed_n is None else 2
    if np.count_nonzero(good) < need:
        raise ValueError(
            f"roughness_map: only {int(np.count_nonzero(good))} angles have a registered mean signal "
            f">= {snr_min:g} x noise ({need} needed for {model})"
        )
    angle_snr = [
        {
            "angle_deg": float(a),
            "mean_signal": float(ms),
            "noise_sd": float(np.sqrt(noise.var(ms))),
            "snr": float(r),
            "fitted": bool(g),
        }
        for a, ms, r, g in zip(sub.angles_deg, noise.mean_signal, snr, good, strict=True)
    ]
    per_angle = [
        {"angle_deg": float(a), "var": float(v)}
        for a, v in zip(sub.angles_deg, noise.per_angle_var, strict=True)
    ]
    fit_angles = None if good.all() else np.flatnonzero(good)
    sub = _restrict(sub, good)
    check_stop(stop)
    timings["noise_s"] = time.perf_counter() - t1
    timings["noise_cpu_s"] = time.thread_time() - c1
    t1, c1 = time.perf_counter(), time.thread_time()
    pool_cpu: list[float] = []  # CPU seconds of the fit's worker threads
    kw = {
        "slope_bounds": slope_bounds,
        "n_bounds": n_bounds,
        "fixed_n": fixed_n,
        "noise": noise,
        "snr_min": snr_min,
    }
    fitted = stack if fit_angles is None else [stack[k] for k in fit_angles]  # views, no copy
    # the window fit and the estimator's bias need the stack and the noise model, not the map: they
    # run on their own thread beside the fit's strips instead of after them, on one core
    from concurrent.futures import ThreadPoolExecutor, wait

    window_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="map-window")
    window_args = (fitted, sub, noise, snr_min, slope_bounds, n_bounds, fixed_n, model in BK_MODELS)
    window = window_pool.submit(_timed, _window_part, *window_args)
    window_pool.shutdown(wait=False)
    try:
        edge = max(16, int(chunk))
        rows = _compute(stack, smoothed, sub, scheduler, edge, fit_angles, pool_cpu, stop, **kw)
    except BaseException:
        wait([window])  # a stopped or failed fit ends after it (~0.1 s; it writes no file)
        raise
    timings["fit_s"] = time.perf_counter() - t1
    timings["fit_cpu_s"] = time.thread_time() - c1 + sum(pool_cpu)
    del smoothed
    valid = rows[4] > 0.5
    fits_n = model in BK_MODELS
    slope32 = rows[0].astype(np.float32)
    n32 = rows[2].astype(np.float32) if fits_n else None
    slope_stats = _stats(rows[0][valid])
    n_stats = _stats(rows[2][valid]) if fits_n else None
    drawing = None
    check_stop(stop)
    if out_dir is not None:  # the value maps do not depend on the σ calibration: drawn meanwhile
        from analysis.maps.output import write_value_pngs

        head = (model, block, sub.angles_deg)
        stats = (dict(slope_stats), dict(n_stats or {}))  # copies: the summary adds to its own
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="map-write")
        values = (slope32, n32, valid, *stats, Path(out_dir), MAP_FILES, stop)
        drawing = pool.submit(_timed, write_value_pngs, model, block, *values)
        pool.shutdown(wait=False)
    t2, c2 = time.perf_counter(), time.thread_time()
    entries_cut = float(1.0 - rows[7].sum() / (len(fitted) * rows[7].size)) if rows[7].size else 0.0
    (win, bias), window_wall, window_cpu = window.result()
    sigma_cal = calibrate_rows(rows, design.table is not None and fixed_n is None, bias=bias)
    # Eqs. C1-C3 after the fit, plus any wait for the window fit and estimator bias (run beside the
    # fit: their own wall and CPU in window_s, window_cpu_s)
    timings["calibrate_s"] = time.perf_counter() - t2
    timings["calibrate_cpu_s"] = time.thread_time() - c2
    timings["window_s"] = window_wall
    timings["window_cpu_s"] = window_cpu
    noise_info = noise.as_dict()
    noise_info["per_angle_var"] = per_angle
    summary: dict[str, Any] = {
        "model": model,
        "block": block,
        "shape": list(valid.shape),
        "angles_deg": [float(a) for a in sub.angles_deg],
        "geometry": geo.to_dict(),
        "valid_fraction": float(valid.mean()),
        "at_bound_fraction": float((rows[5] > 0.5)[valid].mean()) if valid.any() else 0.0,
        "slope": slope_stats,
        "window_fit": {"slope": float(win[0]), "slope_sigma": float(win[1]), "valid": bool(win[4] > 0.5)},
        "structure_error": design.structure_error,
        "fixed_n": fixed_n if fits_n else None,
        "snr_min": float(snr_min),
        "angles_cut": cut,
        "angle_snr": angle_snr,
        "entries_cut_fraction": entries_cut,
        "noise_model": noise_info,
        "sigma_calibration": sigma_cal,
        "estimator_bias": bias,
    }
    summary["slope"]["block_medians"] = _block_medians(rows[0], valid)
    if fits_n:
        summary["n"] = n_stats
        summary["n"]["block_medians"] = _block_medians(rows[2], valid)
        summary["window_fit"].update({"n": float(win[2]), "n_sigma": float(win[3])})
    result = MapResult(
        model=model,
        angles_deg=sub.angles_deg,
        block=block,
        slope=slope32,
        slope_sigma=rows[1].astype(np.float32),
        n=n32,
        n_sigma=rows[3].astype(np.float32) if fits_n else None,
        valid=valid,
        at_bound=rows[5] > 0.5,
        chi2=rows[6],
        n_used=rows[7].astype(np.int64),
        summary=summary,
        u=u,
        v=v,
        boxes=used_boxes,
        timings=timings,
    )
    if drawing is not None:
        t3, c3 = time.perf_counter(), time.thread_time()
        from analysis.maps.output import in_order, write_sigma_maps, write_value_tiffs

        if stop is not None and stop.is_set():
            wait([drawing])  # it stops before its next file
            check_stop(stop)
        # the TIFFs here, while the PNGs are drawn (the longer part of the files)
        files = write_value_tiffs(*head, slope32, n32, valid, Path(out_dir), MAP_FILES)
        files.update(write_sigma_maps(*head, result.slope_sigma, result.n_sigma, Path(out_dir), MAP_FILES))
        (values, wall, cpu) = drawing.result()
        files.update(values, summary=Path(out_dir) / MAP_FILES["summary"])
        result.files = in_order(files)
        # the PNGs' thread (beside the σ calibration and the summary), then the TIFFs
        timings["write_s"] = wall + time.perf_counter() - t3
        timings["write_cpu_s"] = cpu + time.thread_time() - c3
    summary["timings"] = timings
    check_stop(stop)
    if result.files:
        text = json.dumps(_finite(summary), indent=2, allow_nan=False)
        Path(result.files["summary"]).write_text(text + "\n")
    return result
