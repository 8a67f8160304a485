"""The response curve's own uncertainty carried to the measurements and the fitted parameters.

The response file keeps the J subset curves g_j of eq. R2 (analysis.radiometry.response,
`members`); the full curve's error behaves like k / sqrt(J) times their spread (k the file's
`inflation`). Every window radiance is linear in g: with the same codes, clip masks, flat field,
dark frames and HDR selection, only the table changes. So each visit's window radiance is
computed again with every member (`visit_deviations`, on the window's bounding box only):

    d_j(v) = W_j(v) / W(v) - 1                                                              (P1)

W(v) the window mean with the file's curve, W_j(v) with member j. A measurement's deviation is
the mean of its visits' d_j, and the normalised curve y(theta) = W(theta) / W(theta_ref) moves by
e_j(theta) = d_j(theta) - d_j(theta_ref). One code's error reaches every angle whose window holds
that code, and the normalisation cancels what all angles share: the ensemble e_j keeps exactly
this correlation. The response's relative standard error of y(theta) is

    u_resp(theta) / y(theta) = k sd_j(e_j(theta)) / sqrt(J)                                   (P2)

(reported per angle). It is not added to the fit's weights: the errors are correlated across
angles, which the fit's diagonal weights cannot express. Instead each member's deviation is
carried through the fit linearised at its optimum, dp_j = G y e_j with G = (A^T V^-1 A)^-1 A^T V^-1
(A the model's Jacobian in the scale and the shape parameters by central differences, V the
fit's variances: se^2, plus (rel y)^2 + abs^2 for a misfit error model), and

    u_resp(p)^2 = k^2 var_j(dp_j) / J,   se(p) -> sqrt(se(p)^2 + u_resp(p)^2)                   (P3)

the 95 % interval widened by the same factor (in the parameter's log space where it is fitted in
one). Derived parameters are left as they are. A fit whose covariance was scaled up by its
reduced chi^2 (misfit) may count a response error twice; with a calibrated response chi^2 ~ 1.
With J = 8 the ensemble has 7 degrees of freedom: u_resp is itself known to about +-27 %.

Checked (slope with the recovered file minus slope with the exact inverse, sim.sensor.code_means,
over u_resp): rms z 0.88 on seeds 21-26 of sim-webcam without vignetting
(bench/results/response_error.md); on the vignetted, flat-corrected seeds 5, 7, 8, 9 z was -0.15,
-0.11, -3.04, -0.93. Over the ten, 9 differences are negative, mean -1.0e-4 (2.5 standard errors
of the mean): a small error common to every pixel subset (a broad offset of the curve, seed 8:
-0.06 % at codes 200..230 against code 128) that the subsets' spread cannot show. Known, not
covered yet.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from analysis.frames import (
    LinearFrame,
    average_frames,
    clip_masks,
    dark_rate_image,
    read_pixels,
    saturation_code,
)
from analysis.radiometry.hdr import clip_signal, is_bracketed, merge_visit
from analysis.radiometry.response import ResponseCurve

REL_STEP = 1e-5  # central-difference step of the Jacobian (relative to the parameter)


def _linear(px: np.ndarray, tables: np.ndarray) -> np.ndarray:
    """Signals of 8-bit pixels `px` (H x W or H x W x C) through `tables` (M x 256 x C): M x H x W."""
    if px.ndim == 3 and tables.shape[2] == px.shape[2]:
        chans = [tables[:, :, c][:, px[:, :, c]] for c in range(px.shape[2])]
        return np.mean(np.stack(chans), axis=0, dtype=np.float32)
    grey = tables.mean(axis=2) if tables.shape[2] > 1 else tables[:, :, 0]
    if px.ndim == 3:
        return np.mean(grey[:, px], axis=3, dtype=np.float32)
    return grey[:, px].astype(np.float32)


def _frames(
    records: Sequence[Any],
    tables: np.ndarray,
    box: tuple[int, int, int, int],
    flat: np.ndarray | None,
    cache: dict[str, np.ndarray] | None = None,
) -> list[list[LinearFrame]] | None:
    """Per table, the LinearFrames of `records` cropped to `box` (x0, y0, x1, y1); None when a frame
    is not an 8-bit encoded one or cannot be read. cache: decoded pixels by path (the dark frames,
    read once for every visit)."""
    x0, y0, x1, y1 = box
    out: list[list[LinearFrame]] = [[] for _ in range(tables.shape[0])]
    for r in records:
        if str(r.meta.get("pixel_format", "")) != "srgb8":
            return None
        try:
            px = cache.get(str(r.path)) if cache is not None else None
            if px is None:
                px = read_pixels(r.path)
                if cache is not None:
                    cache[str(r.path)] = px
        except (OSError, ValueError):
            return None
        if px.dtype != np.uint8 or px.shape[0] < y1 or px.shape[1] < x1:
            return None
        crop = np.ascontiguousarray(px[y0:y1, x0:x1])
        sig = _linear(crop, tables)
        if flat is not None:
            sig = sig / flat[y0:y1, x0:x1]
        sat, blk = clip_masks(crop, saturation_code(r.meta, 255.0))  # as linearise_pixels (srgb8)
        for m in range(tables.shape[0]):
            out[m].append(LinearFrame(sig[m], sat, blk, float(r.exposure_s), float(r.gain)))
    return out


def member_tables(curve: ResponseCurve) -> np.ndarray | None:
    """(J + 1) x 256 x C tables: the file's curve first, then its J members; None without members."""
    if curve.members is None:
        return None
    return np.concatenate([curve.linear[None], curve.members]).astype(np.float32)


def visit_deviations(
    groups: Mapping[int, Sequence[Any]],
    darks: Sequence[Any],
    visits: Sequence[Any],
    cfg: Any,
    curve: ResponseCurve,
    flat: np.ndarray | None,
    origin: tuple[int, int] = (0, 0),
) -> dict[int, np.ndarray]:
    """d_j of eq. P1 (J values) for every valid visit (keyed by step) whose frames are 8-bit
    encoded; groups: the visit's frame records by step; origin: where the visits' window masks
    start in the frame (a fixed window read as a box)."""
    tables = member_tables(curve)
    if tables is None:
        return {}
    out: dict[int, np.ndarray] = {}
    dark_pixels: dict[str, np.ndarray] = {}
    for v in visits:
        recs = groups.get(v.step)
        if not recs or not v.stats.valid or not v.window.mask.any():
            continue
        bx0, by0, bx1, by1 = v.window.bbox
        box = (bx0, by0, bx1, by1)
        mask = v.window.mask[by0 - origin[1] : by1 - origin[1], bx0 - origin[0] : bx1 - origin[0]]
        frames = _frames(recs, tables, box, flat)
        dark_frames = _frames(darks, tables, box, flat, dark_pixels) if darks else None
        if frames is None or mask.shape != (by1 - by0, bx1 - bx0):
            continue
        clip = clip_signal(recs[0].meta, cfg.response, cfg.gamma, cfg.response_lut)
        means = []
        for m, fr in enumerate(frames):
            dark = dark_rate_image(dark_frames[m]) if dark_frames else None
            avg = merge_visit(fr, dark, clip) if is_bracketed(fr) else average_frames(fr, dark)
            means.append(float(np.mean(avg.radiance[mask], dtype=np.float64)))
        if means[0] > 0 and all(math.isfinite(x) for x in means):
            out[v.step] = np.asarray(means[1:]) / means[0] - 1.0
    return out


def _light_deviations(visits: Sequence[Any], devs: Mapping[int, np.ndarray]) -> dict[float, list[np.ndarray]]:
    """The light visits' d_j of eq. P1 grouped by commanded angle (deg, rounded to 1e-6)."""
    by_angle: dict[float, list[np.ndarray]] = {}
    for v in visits:
        if v.kind == "light" and v.step in devs:
            by_angle.setdefault(round(v.angle_deg, 6), []).append(devs[v.step])
    return by_angle


def curve_deviations(
    rows: Sequence[Any], visits: Sequence[Any], devs: Mapping[int, np.ndarray], reference_deg: float
) -> np.ndarray | None:
    """e_j(theta) of eq. P2 for every measurement row (rows x J; 0 where a row has no deviation);
    None when the reference angle has none."""
    if not devs:
        return None
    by_angle = _light_deviations(visits, devs)
    j = len(next(iter(devs.values())))
    d = np.zeros((len(rows), j))
    have = np.zeros(len(rows), dtype=bool)
    for i, m in enumerate(rows):
        got = by_angle.get(round(m.angle_deg, 6))
        if got and m.valid:
            d[i], have[i] = np.mean(got, axis=0), True
    if not have.any():
        return None
    cands = [i for i in range(len(rows)) if have[i]]
    ref = min(cands, key=lambda i: abs(rows[i].angle_deg - reference_deg))
    return np.where(have[:, None], d - d[ref], 0.0)


def white_drift_stderr(
    visits: Sequence[Any], devs: Mapping[int, np.ndarray], inflation: float
) -> float | None:
    """The response's relative standard error of the lamp drift read from the white standard, the
    ratio L_w(last) / L_w(first) of its first and last valid visits (analysis.radiometry.white):
    the two windows sit at different codes when the lamp drifts, so the curve's error does not
    cancel. Eq. P2 on e_j = d_j(last) - d_j(first); None with fewer than two such visits."""
    whites = sorted(
        (v for v in visits if v.kind == "white" and v.step in devs and v.t is not None), key=lambda v: v.t
    )
    if len(whites) < 2:
        return None
    e = devs[whites[-1].step] - devs[whites[0].step]
    return float(angle_stderr(e[None, :], inflation)[0])


def white_factor_stderr(
    rows: Sequence[Any], visits: Sequence[Any], devs: Mapping[int, np.ndarray], inflation: float
) -> list[float | None]:
    """The response's relative standard error of each row's reflectance factor L(theta) / L_w
    (analysis.radiometry.white, eq. W1): eq. P2 on e_j = d_j(theta) - d_j(white), the row's light
    visits against the mean of the white visits (the sample and the standard sit at different
    codes, so the curve's error does not cancel). None where a row or the white has no deviation."""
    whites = [devs[v.step] for v in visits if v.kind == "white" and v.step in devs]
    if not whites:
        return [None] * len(rows)
    white = np.mean(whites, axis=0)
    by_angle = _light_deviations(visits, devs)
    out: list[float | None] = []
    for m in rows:
        got = by_angle.get(round(m.angle_deg, 6))
        if not got or not m.valid:
            out.append(None)
            continue
        e = np.mean(got, axis=0) - white
        out.append(float(angle_stderr(e[None, :], inflation)[0]))
    return out


def angle_stderr(e: np.ndarray, inflation: float) -> np.ndarray:
    """Eq. P2: the relative standard error of each angle's normalised value (rows)."""
    j = e.shape[1]
    return inflation * np.std(e, axis=1, ddof=1) / math.sqrt(j)


def _jacobian(fit: Any, names: Sequence[str]) -> np.ndarray:
    """d(prediction)/d(scale, shape parameters) at the fitted point (central differences)."""
    base = np.asarray(fit.predicted, dtype=np.float64)
    cols = [base / fit.params["scale"].value]
    for name in names:
        v = float(fit.shape_values[name])
        h = REL_STEP * max(abs(v), 1e-3)
        up = dataclasses.replace(fit, shape_values={**fit.shape_values, name: v + h})
        dn = dataclasses.replace(fit, shape_values={**fit.shape_values, name: v - h})
        at = (fit.theta_i, fit.theta_r, fit.phi_r)
        cols.append((up.predict(*at) - dn.predict(*at)) / (2 * h))
    return np.stack(cols, axis=1)


def param_stderr(
    fit: Any, y: np.ndarray, se: np.ndarray, e: np.ndarray, inflation: float
) -> dict[str, float]:
    """Eq. P3: the response's standard error of the fit's scale and shape parameters, from the
    fitted rows' values y, standard errors se and deviations e (rows x J)."""
    names = [n for n in fit.shape_values if n in fit.params and not fit.params[n].derived]
    a = _jacobian(fit, names)
    var = se.astype(np.float64) ** 2
    em = fit.error_model or {}
    if em.get("estimated"):
        var = var + (float(em.get("rel") or 0.0) * fit.predicted) ** 2 + float(em.get("abs") or 0.0) ** 2
    w = 1.0 / np.maximum(var, 1e-300)
    normal = a.T @ (a * w[:, None])
    try:
        gain = np.linalg.solve(normal, (a * w[:, None]).T)
    except np.linalg.LinAlgError:
        return {}
    dp = gain @ (y[:, None] * e)  # P x J
    sd = inflation * np.std(dp, axis=1, ddof=1) / math.sqrt(e.shape[1])
    return {name: float(s) for name, s in zip(["scale", *names], sd, strict=True) if math.isfinite(s)}


def widen(fit: Any, extra: Mapping[str, float]) -> Any:
    """The fit with se -> sqrt(se^2 + extra^2) and each 95 % interval widened by the same factor."""
    params = dict(fit.params)
    for name, u in extra.items():
        p = params.get(name)
        if p is None or p.stderr is None or p.stderr <= 0 or u <= 0:
            continue
        se = math.hypot(p.stderr, u)
        r = se / p.stderr
        ci = p.ci95
        if ci is not None and p.log_space and p.value > 0 and ci[0] > 0:
            ci = (p.value * (ci[0] / p.value) ** r, p.value * (ci[1] / p.value) ** r)
        elif ci is not None:
            ci = (p.value - (p.value - ci[0]) * r, p.value + (ci[1] - p.value) * r)
        params[name] = dataclasses.replace(p, stderr=se, ci95=ci)
    return dataclasses.replace(fit, params=params)


def propagate_response(
    records: Sequence[Any],
    visits: Sequence[Any],
    rows: Sequence[Any],
    good: Sequence[Any],
    fits: Mapping[str, Any],
    cfg: Any,
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Eqs. P1-P3 for an analysis that linearised with a response file (`cfg.response`
    "file:PATH"): (fits with the response's error in their parameters, the report's
    `radiometry.response.propagation` object or None when the file keeps no subset curves)."""
    from analysis.radiometry.files import file_path
    from analysis.radiometry.flat import read_flat
    from analysis.radiometry.response import read_response

    curve, _ = read_response(file_path(cfg.response, "analysis.response"))
    if curve.members is None:
        return dict(fits), None
    flat = None if cfg.flat is None else read_flat(file_path(cfg.flat, "analysis.flat"))[0].flat
    groups: dict[int, list[Any]] = {}
    for r in records:
        if r.kind != "dark":
            groups.setdefault(r.step, []).append(r)
    for g in groups.values():
        g.sort(key=lambda r: r.repeat)
    darks = [r for r in records if r.kind == "dark"]
    box = cfg.window.read_box()
    origin = (0, 0) if box is None else box[:2]
    devs = visit_deviations(groups, darks, visits, cfg, curve, flat, origin)
    e = curve_deviations(rows, visits, devs, cfg.reference_angle_deg)
    if e is None:
        return dict(fits), None
    k = float(curve.inflation)
    rel = angle_stderr(e, k)
    index = {id(m): i for i, m in enumerate(rows)}
    pick = [index[id(m)] for m in good if id(m) in index]
    out = dict(fits)
    per_fit: dict[str, dict[str, float]] = {}
    if len(pick) == len(good):
        y = np.array([m.normalized for m in good])
        se = np.array([m.stderr for m in good])
        for name, fit in fits.items():
            if not getattr(fit, "ok", True) or len(fit.predicted) != len(good):
                continue
            extra = param_stderr(fit, y, se, e[pick], k)
            per_fit[name] = extra
            out[name] = widen(fit, extra)
    info = {
        "members": int(e.shape[1]),
        "inflation": k,
        "method": "each visit's window radiance recomputed with the file's subset curves (eqs. P1-P3 of "
        "analysis.radiometry.propagate); carried through each fit linearised at its optimum",
        "angles": [
            {
                "angle_deg": float(m.angle_deg),
                "rel_stderr": float(rel[i]) if m.valid else None,
                "stderr": float(rel[i] * m.normalized) if m.valid else None,
            }
            for i, m in enumerate(rows)
        ],
        "fits": per_fit,
        "white_drift_rel_stderr": white_drift_stderr(visits, devs, k),
        "white_factor_rel_stderr": white_factor_stderr(rows, visits, devs, k),
    }
    return out, info
