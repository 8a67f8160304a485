"""Empirical scale of the per-pixel σ of a map from the map's own pixel-to-pixel scatter.

The solvers' σ counts what each pixel's residuals show: the temporal noise of the noise model
(`analysis.maps.noise`, Eqs. N1-N2) and the scatter about the fitted curve. One error does not
show there: the sample's texture is resampled from a different footprint at every angle
(W0 cos θ wide in the frame, `analysis.maps.register`), so each pixel's texture factor drifts
smoothly with the angle, and the part of that drift that looks like a slope change moves the
estimate without leaving a residual (simulated sandpaper: σ_m 2.4x too small for vh-rough). It is,
however, independent between pixels a few grains apart, so it shows in the map's scatter. With
second differences at a lag of L map pixels along rows and along columns,

    D_p = x_p − (x_{p−L} + x_{p+L}) / 2,    Var D_p = σ_p² + (σ_{p−L}² + σ_{p+L}²) / 4          (C1)

when the errors of the three pixels are independent and the true x is linear over 2L pixels
(a gradient cancels exactly). The scale is

    k = median_p( |D_p| / √Var D_p ) / 0.6745                                                  (C2)

(0.6745 = the median of |N(0, 1)|) and every σ is multiplied by k r: shrunk as well as widened.
(C2) is exact for normal errors independent between pixels L apart. Where the errors are peaked
with heavy tails (corrected-bk n: most pixels near the truth, some far; n barely determined per
pixel and bounded) D blends three errors towards a normal shape and its median overstates the
median of one error, which is what σ must describe (median |e| / σ = 0.6745); where the errors are
correlated between pixels L apart (vh-rough at 160 x 120: −0.35), D's spread is not that of three
independent errors. So σ is multiplied by

    k r = median_S |ê_p / σ_p| · median_S |D_p / sd D_p| / (0.6745 median_S |D(ê)_p / sd D_p|),
    ê_p = x_p − (T_p − b)                                                                      (C3)

all three medians over the same triples S, those with T_p at their three pixels (r reported as
this scale over k of C2, whose median runs over every valid triple), D(ê) the second difference
(C1) of the residuals at the map's own triples, T_p the median of the 24 pixels (i L, j L),
i, j ∈ −2..2 (`shape_factor`), b the estimator's own median bias (summary `estimator_bias`:
per-pixel fits of noise-only pixels; corrected-bk n at 640 x 480: +0.05, which no difference
between pixels shows). That is the errors' own median in units of σ, whatever their shape or
correlation, times the factor removing what T_p's own error adds (D(x) = D(e) exactly for a
linear truth; T_p's error enters ê and D(ê) alike). The 24 neighbours, the pairing at the map's
own triples and b were chosen on simulated sandpaper seeds 14-17 (640 x 480) and 3-6 (160 x 120,
both models) against the truth, and re-checked there when V2/V3 became second moments about n̂
and the three medians one set of triples (RING 1, 2, 3: the 24 neighbours kept; RING 1 read the
640 x 480 slope 3147/6720, p 2e-7). On those tuning seeds, median |error| / σ per seed and grid
pixels within 0.6745 σ (two-sided binomial p): corrected-bk 640 x 480 n 0.658-0.670, 3419/6720
(p 0.15), slope 0.686-0.688, 3374/6720 (p 0.74); 160 x 120 n 0.657-0.686, 224/440 (p 0.74),
slope 0.690-0.732, 239/440 (p 0.08), vh-rough 0.669-0.706, 223/440 (p 0.81). Then on seeds nobody
had run (tests/analysis/test_map_calibration.py): 640 x 480 n (seeds 50-52) 0.658-0.664,
2563/5040 (p 0.23); 160 x 120 (seeds 56-58) corrected-bk slope 0.707-0.712, 167/330 (p 0.87), n
0.672-0.700, 162/330 (p 0.78), vh-rough 0.674-0.686, 148/330 (p 0.07). (Before, with central
moments and C3's k over all triples: seeds 40-42 n 0.679-0.686, 2439/5040, p 0.023.)
L = 6 pixels: beyond the resampling kernel (bilinear, the foreshortened footprint) and a few
texture grains at the simulated frame sizes; the median ignores the pairs that straddle an edge
between regions of different slope (each such edge spoils about 2L/width of the pairs). Chosen on
simulated sandpaper seeds 3-4; tested on other seeds (tests/analysis/test_map_calibration.py).
A map smaller than 2L + 1 pixels along both axes, or with fewer than `MIN_TRIPLES` valid
triples, keeps k = 1, and r = 1 where fewer than `MIN_TRIPLES` triples have T_p at all three
pixels (a map smaller than 4L + 1 along an axis has none; reported).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

LAG = 6
MIN_TRIPLES = 50
# Triples used at most (evenly strided): the median's relative error is then ~0.3 %, and a 2 MP
# map does not pay a partition of millions of values per parameter.
MAX_TRIPLES = 200_000
_MEDIAN_ABS_NORMAL = 0.6744897501960817


def scale_parts(
    value: np.ndarray, sigma: np.ndarray, valid: np.ndarray, lag: int = LAG, offset: float = 0.0
) -> tuple[float, float, int]:
    """(k of Eq. C2, r of Eq. C3, triples) for one (rows, cols) map: value, its σ and the valid
    mask; pixels with σ not finite or 0 are left out; offset: the estimator's median bias (Eq. C3).
    σ is scaled by k r; (1.0, 1.0, n) where fewer than MIN_TRIPLES triples exist."""
    x = np.asarray(value, dtype=np.float64)
    s2 = np.asarray(sigma, dtype=np.float64) ** 2
    ok = np.asarray(valid, dtype=bool) & np.isfinite(s2) & (s2 > 0)
    full = bool(ok.all())  # every pixel usable (the common case): the triples without a search
    uses: list[tuple[int, int, np.ndarray | None]] = []  # (axis, triples, their indices; None: all)
    for axis in (0, 1):
        if x.shape[axis] < 2 * lag + 1:
            continue
        if full:
            uses.append((axis, (x.shape[axis] - 2 * lag) * x.shape[1 - axis], None))
            continue
        oks = np.moveaxis(ok, axis, 0)
        use = np.flatnonzero(oks[lag:-lag] & oks[: -2 * lag] & oks[2 * lag :])
        if use.size:
            uses.append((axis, use.size, use))
    if not uses:
        return 1.0, 1.0, 0
    # every step-th triple of both axes in turn (evenly strided), computed for those only
    total = sum(count for _, count, _ in uses)
    step = -(-total // MAX_TRIPLES) if total > MAX_TRIPLES else 1
    q: list[np.ndarray] = []
    start = 0
    ny, nx = x.shape
    xf, sf = np.ravel(x), np.ravel(s2)
    for axis, count, use in uses:
        first = (-start) % step
        # use counts the triples in order, so with every triple usable use[k] = k
        pick = np.arange(first, count, step) if use is None else use[first::step]
        start += count
        # the picked triples' lower, centre and upper members as flat indices of the map (use
        # counts the triples in the order of the axis moved first), each value gathered once
        if axis == 0:
            lower, shift = pick, lag * nx
        else:
            col, row = np.divmod(pick, ny)
            lower, shift = row * nx + col, lag
        xl, xc, xu = (xf[lower + i * shift] for i in range(3))
        sl_, sc, su = (sf[lower + i * shift] for i in range(3))
        sd = np.sqrt(sc + 0.25 * (sl_ + su))
        q.append(np.abs(xc - 0.5 * (xl + xu)) / sd)
    allq = np.concatenate(q)
    if allq.size < MIN_TRIPLES:
        return 1.0, 1.0, int(allq.size)
    k = float(np.median(allq)) / _MEDIAN_ABS_NORMAL
    if not np.isfinite(k) or k <= 0:
        return 1.0, 1.0, int(allq.size)
    shape = shape_factor(x, s2, ok, lag, offset)
    if shape is None:
        return k, 1.0, int(allq.size)
    # Eq. C3 over its own triples S: median |ê / σ|_S · median |D(x) / sd|_S / median |D(ê) / sd|_S
    # / 0.6745; r reported against k of (C2), whose median runs over all valid triples
    r_s, d_s = shape
    return k, r_s * d_s / _MEDIAN_ABS_NORMAL / k, int(allq.size)


# Triples of the shape factor (Eq. C3), both axes together: its median ratio then has a relative
# error of ~0.6 % (a 2 MP map pays ~0.1 s per parameter for it, not a median of 24 per pixel).
SHAPE_PIXELS = 50_000
# The 24 neighbours of T_p in Eq. (C3), in lags: (i, j), i, j in -2..2, not (0, 0).
RING = 2
_RING = [(dy, dx) for dy in range(-RING, RING + 1) for dx in range(-RING, RING + 1) if (dy, dx) != (0, 0)]


def shape_centres(ok: np.ndarray, lag: int = LAG) -> list[np.ndarray]:
    """Flat indices (ascending, of the (rows, cols) map) of the centres of the triples of Eq. (C3)
    along axis 0, then axis 1: the centre and its two members L apart have T, i.e. they and their
    24 neighbours (i L, j L) are valid (none within 2 L of an edge). With every pixel valid these
    are two rectangles of the map, built without the search (the same indices)."""
    ny, nx = ok.shape
    reach = RING * lag
    if ok.all():
        def rect(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
            rows, cols = np.arange(r0, max(r0, r1)), np.arange(c0, max(c0, c1))
            return (rows[:, None] * nx + cols[None, :]).ravel()

        return [
            rect(reach + lag, ny - reach - lag, reach, nx - reach),
            rect(reach, ny - reach, reach + lag, nx - reach - lag),
        ]
    # has_t: the pixel and its 24 neighbours valid (False within reach of an edge)
    has_t = np.zeros_like(ok)
    core = ok[reach : ny - reach, reach : nx - reach].copy()
    for dy, dx in _RING:
        core &= ok[reach + dy * lag : ny - reach + dy * lag, reach + dx * lag : nx - reach + dx * lag]
    has_t[reach : ny - reach, reach : nx - reach] = core
    centres: list[np.ndarray] = []
    for axis in (0, 1):
        h = np.moveaxis(has_t, axis, 0)
        trip = h[lag:-lag] & h[: -2 * lag] & h[2 * lag :]
        centres.append(np.flatnonzero(np.moveaxis(np.pad(trip, [(lag, lag), (0, 0)]), 0, axis)))
    return centres


def shape_factor(
    x: np.ndarray, s2: np.ndarray, ok: np.ndarray, lag: int = LAG, offset: float = 0.0
) -> tuple[float, float] | None:
    """(r_S, d_S) of Eq. (C3) over its triples S (those with T at all three pixels): r_S = median
    |ê_p| / σ_p over the median of |D(ê)_p| / sd D_p, D(ê) the second difference of Eq. (C1) of
    the residuals ê_p = x_p − (T_p − offset) at the map's own triples, sd D_p as in (C1); d_S =
    median |D(x)_p| / sd D_p over the same triples. The scale is k r = r_S d_S / 0.6745 =
    median |ê / σ| / 0.6745 · median |D(x) / sd| / median |D(ê) / sd|, all three medians over S (k
    of (C2) runs over all valid triples, a third more at 160 x 120 with L = 6: the errors near
    edges and invalid pixels would enter r otherwise): the errors' own median in units of σ (what
    σ has to describe, median |e| / σ = 0.6745, whatever the errors' shape: corrected-bk n is
    peaked with heavy tails, n barely determined per pixel and bounded), times the factor that
    removes what T_p's own error adds to ê
    (D(x) = D(e) exactly for a linear truth, while T_p's error enters ê and D(ê) alike). Taken at the
    map's own triples, D(ê) keeps whatever correlation the errors have between pixels L apart
    (vh-rough at 160 x 120: −0.35), as D(x) does.

    T_p: the median of the 24 neighbours at (i L, j L), i, j ∈ −2..2 (a symmetric set: its median
    is a linear truth at p exactly; 24 rather than 8 halves T_p's own random error). offset: the
    estimator's own median bias (summary `estimator_bias`: median of per-pixel fits of noise-only
    pixels minus their truth), so that T_p − offset estimates the truth, not the median of the
    estimates (corrected-bk n at 640 x 480: +0.05, a fifth of median |e|; D(x) cannot see it). Up
    to SHAPE_PIXELS evenly strided triples of both axes. None where fewer than MIN_TRIPLES triples
    have T at all three pixels."""
    ny, nx = x.shape
    reach = RING * lag
    if ny < 2 * reach + 1 or nx < 2 * reach + 1:
        return None
    xf, sf = np.ravel(x), np.ravel(s2)
    ring_off = np.array([(dy * nx + dx) * lag for dy, dx in _RING])
    centres = shape_centres(ok, lag)
    steps = [lag * nx, lag]
    total = sum(c.size for c in centres)
    if total < MIN_TRIPLES:
        return None
    stride = -(-total // SHAPE_PIXELS)

    def resid(q: np.ndarray) -> np.ndarray:
        # the median of each pixel's 24 neighbours: the rows (pixels x 24) sorted in place and the
        # mean of the middle two, the same values as np.median(axis=0) of the (24, pixels) gather
        # (whose partition runs column by column: ~2x the time)
        ring = xf[q[:, None] + ring_off[None, :]]
        ring.sort(axis=1)
        mid = ring.shape[1] // 2  # 24 neighbours: an even count
        return xf[q] - ((ring[:, mid - 1] + ring[:, mid]) * 0.5 - offset)

    num: list[np.ndarray] = []
    den: list[np.ndarray] = []
    dx: list[np.ndarray] = []
    for idx, shift in zip(centres, steps, strict=True):
        c = idx[::stride]
        if not c.size:
            continue
        ec, el, eu = resid(c), resid(c - shift), resid(c + shift)
        sd = np.sqrt(sf[c] + 0.25 * (sf[c - shift] + sf[c + shift]))
        num.append(np.abs(ec) / np.sqrt(sf[c]))
        den.append(np.abs(ec - 0.5 * (el + eu)) / sd)
        dx.append(np.abs(xf[c] - 0.5 * (xf[c - shift] + xf[c + shift])) / sd)
    blended = float(np.median(np.concatenate(den)))
    d_s = float(np.median(np.concatenate(dx)))
    r = float(np.median(np.concatenate(num))) / blended if blended > 0 else math.nan
    ok_r = math.isfinite(r) and r > 0 and math.isfinite(d_s) and d_s > 0
    return (r, d_s) if ok_r else None


def calibrate_rows(
    rows: np.ndarray, fits_n: bool, lag: int = LAG, bias: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Scale the σ rows of a fitted (_ROWS, rows, cols) block of `roughness_map` in place (row 1:
    σ_slope, row 3: σ_n when n is fitted) by Eqs. (C2)-(C3); bias: the summary `estimator_bias`
    (its "slope" and "n", the estimator's median bias, centre Eq. C3; None: 0); returns the
    summary `sigma_calibration` (per parameter: scale = k r, shape_factor = r, triples, offset)."""
    valid = rows[4] > 0.5
    out: dict[str, Any] = {
        "equation": "sigma *= scale = median(|e| / sigma) median(|D| / sd(D)) / (0.6745 median(|D(e)| / "
        "sd(D))) over the triples with the 24 neighbours, D = x_p - (x_(p-L) + x_(p+L)) / 2, e = x - "
        "(median of the 24 neighbours at lags L, 2L - the estimator's median bias); shape_factor = "
        "scale / (median(|D| / sd(D)) / 0.6745 over all valid triples)",
        "lag_px": int(lag),
    }
    pairs = [("slope", 0, 1)] + ([("n", 2, 3)] if fits_n else [])
    for name, iv, isg in pairs:
        offset = float((bias or {}).get(name, 0.0))
        offset = offset if np.isfinite(offset) else 0.0
        k, r, triples = scale_parts(rows[iv], rows[isg], valid, lag, offset)
        rows[isg] *= k * r  # k r > 0 and finite: an undetermined σ (inf) stays inf
        out[name] = {"scale": k * r, "shape_factor": r, "triples": triples, "offset": offset}
    return out
