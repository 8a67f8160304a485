"""Noise model of a registered stack, estimated from the data itself, and the per-entry weights of
the per-pixel log fits.

Per pixel p and angle j the registered intensity I_jp (linear, any unit) has the variance

    V(I) = σ0² + g · I                                                                      (N1)

σ0²: the floor (read noise, quantisation, dark and background shot noise, in unit²); g: the shot
noise per unit intensity (the gain in unit per electron). A relative term c² I² (texture mismatch
of the resampled footprints) is left out on purpose: that mismatch is correlated across angles, and
weighting it as independent noise moved the fitted slopes away from the truth in the simulated
tests (patches: median error 0.21 % instead of 0.13 %). Its effect on the σ of the estimates is
taken from the map's own pixel-to-pixel scatter instead (`analysis.maps.calibrate`, Eqs. C1-C3).
The log-domain fit needs, to first order,

    Var(ln I) ≈ V(Î) / Î²,      E[ln I] ≈ ln Î − V(Î) / (2 Î²)                               (N2)

where Î is the *expected* intensity. Using the pixel's own noisy value there (w = I) correlates the
weight with the noise and, with the entries ≤ 0 dropped, biases low-signal angles upward (selection
bias in log space). Here Î is the stack smoothed over `smooth` × `smooth` sample pixels per angle
(normalised box filter, masked pixels excluded): its noise is 1/smooth² of a pixel's, and it follows
a spatially varying slope. The second term of (N2) is added back to ln I.

Estimation (no ground truth, no simulator internals): a pilot fit at fixed n (closed form, on up to
`PILOT_PIXELS` pixels spread over the map, weights from Î) predicts every pixel at every angle;
the mean squared linear residual per angle, v_j, is regressed on the registered mean signal Ī_j
with (N1) by non-negative least squares in relative terms. Angles whose mean signal is ≈ 0 (near
grazing) fix σ0², bright angles g. The pilot runs twice: first on the angles whose mean signal is
≥ 1 % of the peak with weights Î, then with the weights of the first model on the angles and entries
that pass the SNR cut. The per-angle signal-to-noise ratio is
SNR_j = Ī_j / √V(Ī_j); the map leaves out angles with SNR_j < k and, inside the kept angles,
entries whose smoothed intensity is below k √V(Î_jp) (selection on Î, not on the pixel's own
value).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Pixels of the pilot fit (strided over the map): enough for per-angle variances to ~1 %.
PILOT_PIXELS = 16384
# Smallest variance, relative to the brightest mean signal (noiseless data: no division by zero).
_TINY = 1e-12
# First pilot (no noise model yet): angles whose mean signal is at least this fraction of the peak.
_BRIGHT = 1e-2


@dataclass
class NoiseModel:
    """V(I) = floor_var + gain · I (Eq. N1), in the stack's units.

    per_angle_var: the measured v_j of the pilot residuals (same order as the angles given to
    `estimate_noise`); mean_signal: Ī_j; pilot_pixels: pixels of the pilot fit."""

    floor_var: float
    gain: float
    mean_signal: np.ndarray = field(default_factory=lambda: np.zeros(0))
    per_angle_var: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pilot_pixels: int = 0
    smooth: int = 1

    def var(self, intensity: np.ndarray) -> np.ndarray:
        """V(I) of Eq. (N1) (I clipped at 0 in the shot term), same shape as intensity."""
        i = np.asarray(intensity, dtype=np.float64)
        return self.floor_var + self.gain * np.maximum(i, 0.0)

    def snr(self, intensity: np.ndarray) -> np.ndarray:
        """I / √V(I) (0 where I ≤ 0)."""
        i = np.asarray(intensity, dtype=np.float64)
        return np.where(i > 0, i, 0.0) / np.sqrt(self.var(i))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (map_summary.json `noise_model`)."""
        return {
            "equation": "V(I) = floor_var + gain * I",
            "floor_var": float(self.floor_var),
            "floor_sd": float(np.sqrt(self.floor_var)),
            "gain": float(self.gain),
            "pilot_pixels": int(self.pilot_pixels),
            "smooth_px": int(self.smooth),
            "per_angle_var": [float(v) for v in self.per_angle_var],
            "source": "per-angle residual scatter of a fixed-n pilot fit of the registered stack",
        }


def smooth_stack(stack: np.ndarray, size: int) -> np.ndarray:
    """Normalised size × size box mean of each frame of a (J, rows, cols) stack, NaN (masked)
    pixels excluded; NaN where the box holds no finite pixel. float32."""
    if size <= 1:
        return np.asarray(stack, dtype=np.float32).copy()
    import cv2  # box filter; a pure-analysis dependency (no camera is opened)

    out = np.empty(stack.shape, dtype=np.float32)
    k = (int(size), int(size))
    for j, frame in enumerate(stack):
        f = np.ascontiguousarray(frame, dtype=np.float32)
        ok = np.isfinite(f)
        if ok.all():  # the common case: one pass of the box filter, into the frame's plane
            plane = out[j]
            got = cv2.blur(f, k, plane, (-1, -1), cv2.BORDER_REPLICATE)
            if not np.shares_memory(got, plane):  # OpenCV gave a new array after all
                plane[...] = got
            continue
        num = cv2.blur(np.where(ok, f, np.float32(0.0)), k, borderType=cv2.BORDER_REPLICATE)
        den = cv2.blur(ok.astype(np.float32), k, borderType=cv2.BORDER_REPLICATE)
        some = den > 0.5 / (size * size)
        np.divide(num, den, out=out[j], where=some)
        out[j][~some] = np.nan
    return out


def frame_means(stack: np.ndarray) -> np.ndarray:
    """Ī_j: mean of the finite pixels of each frame (0 for a frame without one), float64."""
    out = np.zeros(stack.shape[0])
    for j, frame in enumerate(stack):
        total = float(np.sum(frame, dtype=np.float64))
        if np.isfinite(total):
            out[j] = total / frame.size
        else:
            ok = np.isfinite(frame)
            out[j] = float(np.mean(frame[ok], dtype=np.float64)) if ok.any() else 0.0
    return out


def _pilot_residual_var(
    vals: np.ndarray,
    sm: np.ndarray,
    mean: np.ndarray,
    t: np.ndarray,
    offset: np.ndarray,
    var_log: np.ndarray | None,
) -> tuple[np.ndarray, int]:
    """v_j: mean squared linear residual per angle of a closed-form fit of ln I = a − β t + offset
    on strided pixels, corrected for the 2 fitted parameters. var_log None: weights Î on the
    angles whose mean signal is ≥ `_BRIGHT` of the brightest (no noise model yet); else weights
    1/var_log (inf: left out)."""
    from analysis.maps.solve_vh import fit_vh

    j = vals.shape[0]
    fin = np.isfinite(vals)
    ok = fin & (vals > 0) & np.isfinite(sm) & (sm > 0)
    if var_log is None:
        ok &= (mean >= _BRIGHT * max(float(mean.max()), 0.0))[:, None]
        w = np.where(ok, sm, 0.0)
        y = np.log(np.where(ok, vals, 1.0))
    else:
        vl = var_log.astype(np.float64)
        ok &= np.isfinite(vl)
        w = np.where(ok, 1.0 / np.where(ok, vl, 1.0), 0.0)
        y = np.log(np.where(ok, vals, 1.0)) + 0.5 * np.where(ok, vl, 0.0)
    peak = w.max(axis=0)
    w /= np.where(peak > 0, peak, 1.0)
    fit = fit_vh(y, w, t, offset, reweight=False)
    good = fit.valid & (fit.n_used >= 3)
    if not good.any():
        return np.zeros(j), 0
    with np.errstate(over="ignore", under="ignore"):
        pred = np.exp(np.clip(fit.a[good] - fit.beta[good] * t[:, None] + offset[:, None], -700.0, 700.0))
    res = np.where(fin[:, good], vals[:, good] - pred, 0.0)
    cnt = fin[:, good].sum(axis=1)
    used = float(np.mean(fit.n_used[good]))
    dof = used / max(used - 2.0, 1.0)
    v = (res * res).sum(axis=1) / np.maximum(cnt, 1) * dof
    return v, int(good.sum())


def _regress(mean: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """(σ0², g) of Eq. (N1) from v_j against Ī_j: non-negative least squares in relative terms."""
    top = max(float(np.max(np.abs(mean))) if mean.size else 1.0, 1e-300)
    tiny = (_TINY * top) ** 2
    use = np.isfinite(v) & (v >= 0) & np.isfinite(mean)
    if not use.any():
        return tiny, 0.0
    im = np.maximum(mean[use], 0.0)
    scale = 1.0 / (v[use] + tiny)
    cols = np.stack([np.ones_like(im), im / top], axis=1)
    sol = nnls2(cols * scale[:, None], v[use] * scale)
    return max(float(sol[0]), tiny), float(sol[1]) / top


def nnls2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """argmin ||a x − b||₂ over x ≥ 0 for a of two columns (m, 2): the problem is convex, so its
    minimum is the unconstrained least-squares solution where that is ≥ 0, else the better of
    the two one-column solutions clipped at 0 (the optimum then lies on a face x_i = 0). Exact,
    as `scipy.optimize.nnls` (tests/analysis/test_map_fast_paths.py), whose import costs ~0.4 s of
    every `gonio analyze --map`."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cands = []
    sol = np.linalg.lstsq(a, b, rcond=None)[0]
    if np.all(sol >= 0):
        cands.append(sol)
    for i in (0, 1):
        aa = float(a[:, i] @ a[:, i])
        x = np.zeros(2)
        x[i] = max(float(a[:, i] @ b) / aa, 0.0) if aa > 0 else 0.0
        cands.append(x)
    res = [float(np.sum((a @ x - b) ** 2)) for x in cands]
    return cands[int(np.argmin(res))]


def estimate_noise(
    stack: np.ndarray,
    smooth: np.ndarray,
    t: np.ndarray,
    offset: np.ndarray,
    size: int,
    snr_min: float = 5.0,
) -> NoiseModel:
    """The noise model (N1) of a registered (J, rows, cols) stack (module docstring): a pilot on
    the bright angles, then one more pilot weighted by that model on the angles and entries that
    pass the SNR cut, and the model from its residuals.

    smooth: `smooth_stack(stack, size)`; t, offset: the per-angle terms of the log-linear pilot
    model (an n-free model at a fixed reference n)."""
    mean = frame_means(stack)
    tt, off = np.asarray(t, float), np.asarray(offset, float)
    j = stack.shape[0]
    p = int(np.prod(stack.shape[1:]))
    idx = np.unique(np.linspace(0, p - 1, min(p, PILOT_PIXELS)).astype(np.int64))
    vals = stack.reshape(j, p)[:, idx].astype(np.float64)
    sm = smooth.reshape(j, p)[:, idx].astype(np.float64)
    v, pixels = _pilot_residual_var(vals, sm, mean, tt, off, None)
    model = NoiseModel(*_regress(mean, v), mean, v, pixels, int(size))
    if pixels:
        keep = model.snr(mean) >= snr_min
        vl = log_variance(model, sm, snr_min)
        vl[~keep] = np.inf
        v2, pixels2 = _pilot_residual_var(vals, sm, mean, tt, off, vl)
        if pixels2:
            model = NoiseModel(*_regress(mean, v2), mean, v2, pixels2, int(size))
    return model


def log_variance(noise: NoiseModel, smooth: np.ndarray, snr_min: float) -> np.ndarray:
    """Var(ln I) per entry from the smoothed intensity (Eq. N2), float64 of smooth's shape; inf
    where Î is not finite or Î < snr_min · √V(Î) (entry left out of the fit)."""
    s = np.asarray(smooth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        fine = s > 0  # False for NaN
    safe = np.where(fine, s, 1.0)
    var = noise.var(safe)
    s2 = safe * safe
    keep = fine & (s2 >= (snr_min * snr_min) * var)
    var /= s2
    var[~keep] = np.inf
    return var
