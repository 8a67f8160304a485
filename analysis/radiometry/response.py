"""The camera's inverse response g(z): 8-bit code z -> linear signal, recovered from a bracket.

Recovery (`recover_response`): K frames of a static scene at exposures t_k (s) go to OpenCV's
`createCalibrateRobertson` (Robertson, Borman & Stevenson 1999: g(z) = mean over the samples
with code z of E_i t_k, alternated with E_i = sum_k w(z_ik) t_k g(z_ik) / sum_k w(z_ik) t_k^2) or
`createCalibrateDebevec` (Debevec & Malik 1997: least squares for ln g with a smoothness term),
per channel. g is known up to one factor per channel; it is normalised to g(z_n) = 1,

    g_norm(z) = g(z) / g(z_n)                                                               (R1)

with z_n the code nearest NORM_CODE that every pixel subset measured (recorded as `norm_code`).

Mean-preserving correction (`mean_preserving`). Robertson's g(z) is the conditional mean of the
exposure level x = E t given the code, E[x | z]: where the noise spans a code or more (the dark
codes of an 8-bit camera) it leans towards the more frequent levels and the less noisy side, by
about -(sigma_x / x)^2 (-1 % at code 6 of configs/sim-webcam.toml, -0.4 % at code 9). A window
mean needs the opposite regression, a g whose average over the noise is the level:

    E[g(z) | x] = x   for every level x                                                     (R3)

g is corrected by a smooth factor, g(z) exp(c(z)) with c piecewise linear in ln z through
CORRECTION_KNOTS, chosen by weighted least squares of eq. R3 over the samples binned by level
(1 / LEVEL_BINS_PER_STOP stop bins of x = E_i t_k, E_i from the codes 32..224 of pixels that have
at least 3 of them; bins with more than MAX_CLIPPED of their samples at code 0 or 255 left out,
code 0 counting as g = 0 as the analysis reads it), Gauss-Newton, E_i recomputed each of
CORRECTION_ITERATIONS passes. The correction is smooth on purpose: eq. R3 constrains g only
through the noise-blurred code histogram, so a code-to-code ripple is invisible to window means
and left as Robertson found it. On configs/sim-webcam.toml (seed 5) the fit of the calibrated
webcam had reduced chi^2 5.9 (the slope's interval 2.8x a 16-bit linear camera's) without it and
0.54 with it (1.03x; 1.32x once the curve's own error is propagated); docs/decisions.md,
"Radiometry". The knots are 1-2 codes apart below code 8, closer than a noise of one code lets
eq. R3 resolve: there the correction can oscillate (tests/radiometry/test_radiometry_units.py).

Uncertainty: the pixels are split into `subsets` interleaved column sets, the method (and the
correction) is run on each, and the standard error of the full-data curve is the spread of the
subset curves,

    u(z) = k * sd_j(g_j(z)) / sqrt(J)    (J subsets, each with 1/J of the samples)         (R2)

(the full estimate behaves like the mean of J independent ones). The subsets share the exposures,
so the part of the error common to every pixel (a ripple with the period of the exposure ladder,
where the scene's spread of radiance does not bridge two neighbouring exposures) is not in the
spread; k = SUBSET_INFLATION covers it: on configs/sim-webcam.toml (seed 3, 53 exposures over
-10..+3 stops, eq. R3 applied) the rms of (g - g_true) / (sd / sqrt(J)) over codes 15..250 was
1.59 against the exact inverse (sim.sensor.code_means), 2.08 before eq. R3; checked on seed 11 by
tests/radiometry/test_webcam_acceptance.py. The J subset curves are kept in the file
(`members`): analysis.radiometry.propagate carries them through every window and the fit, so the
response's error reaches the measurements with its correlation across angles. Codes with fewer
than MIN_SAMPLES samples are outside the valid range; there the curve is interpolated
monotonically between valid neighbours (0 at code 0, linear extrapolation to 255) and u is set
to the value itself (100 %). The curve is made non-decreasing.

Coverage (`coverage`): the subsets share the exposure ladder, so eq. R2 holds only where the
ladder and the scene's spread of radiance together sample the exposure levels evenly. With E_i
the pixel's radiance (least squares over its unclipped codes, E_i = sum_k t_k g(z_ik) /
sum_k t_k^2) the levels sampled are log2(E_i t_k); `coverage` is the 5th over the 95th
percentile of their histogram in COVERAGE_BIN_STOPS-wide bins between the valid codes' levels
(1 = even). An uneven ladder leaves a ripple of its period that u does not cover (0.5-stop
spacing on configs/sim-webcam.toml: coverage 0.25, bench/results/response.md). Below
FULL_COVERAGE `gonio calibrate response` warns; the file records the value.

File (`write_response` / `read_response`, JSON, format RESPONSE_FORMAT): method, channels (each
`linear`, `uncertainty`, `samples`: 256 values, and `members`: the J subset curves, optional),
`valid_codes` [lo, hi], `norm_code`, `inflation` (k), `exposures_s`, `camera` (identity),
`capture` (angle, frames, ...). `[analysis] response = "file:PATH"` linearises 8-bit frames with
`table(...)` (codes -> g_norm, per channel).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis.radiometry.files import sha256_of, write_new

RESPONSE_FORMAT = "goniorig-response/1"
NORM_CODE = 128
MIN_SAMPLES = 20
COVERAGE_BIN_STOPS = 0.05
FULL_COVERAGE = 0.5
SUBSET_INFLATION = 1.6  # k of eq. R2 (module docstring)
CORRECTION_KNOTS = (1, 2, 3, 4, 6, 8, 11, 16, 22, 32, 45, 64, 90, 128, 180, 254)  # codes, eq. R3
LEVEL_BINS_PER_STOP = 200
MAX_CLIPPED = 0.02
CORRECTION_ITERATIONS = 3
TRUSTED_CODES = (32, 224)  # codes that fix a pixel's radiance E_i in eq. R3
METHODS = ("robertson", "debevec")
LEVELS = 256


@dataclass
class ResponseCurve:
    """An inverse response per channel (arrays LEVELS x C, normalised by eq. R1)."""

    method: str
    linear: np.ndarray
    uncertainty: np.ndarray
    samples: np.ndarray
    valid_codes: tuple[int, int]
    exposures_s: list[float]
    camera: dict[str, Any] = field(default_factory=dict)
    capture: dict[str, Any] = field(default_factory=dict)
    norm_code: int = NORM_CODE
    coverage: float | None = None
    members: np.ndarray | None = None  # J x LEVELS x C subset curves (eq. R2), None in old files
    inflation: float = SUBSET_INFLATION

    @property
    def channels(self) -> int:
        """Number of colour channels (1 for a grey camera)."""
        return int(self.linear.shape[1])

    def to_json(self) -> dict[str, Any]:
        """The file's JSON document."""
        return {
            "format": RESPONSE_FORMAT,
            "method": self.method,
            "norm_code": int(self.norm_code),
            "coverage": self.coverage,
            "inflation": float(self.inflation),
            "valid_codes": [int(self.valid_codes[0]), int(self.valid_codes[1])],
            "exposures_s": [float(t) for t in self.exposures_s],
            "camera": self.camera,
            "capture": self.capture,
            "channels": [
                {
                    "linear": [float(v) for v in self.linear[:, c]],
                    "uncertainty": [float(v) for v in self.uncertainty[:, c]],
                    "samples": [int(v) for v in self.samples[:, c]],
                    **(
                        {}
                        if self.members is None
                        else {"members": [[float(v) for v in m[:, c]] for m in self.members]}
                    ),
                }
                for c in range(self.channels)
            ],
        }


def _as_bgr(image: np.ndarray) -> np.ndarray:
    """OpenCV's calibrators need 3-channel 8-bit images (grey input crashes some builds)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"response recovery needs 8-bit frames (got {img.dtype})")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"response recovery: unsupported frame shape {img.shape}")
    return np.ascontiguousarray(img)


def _run(method: str, images: Sequence[np.ndarray], times: np.ndarray) -> np.ndarray:
    """The method's raw inverse response (LEVELS x 3, float64, arbitrary scale)."""
    import cv2  # lazy: only response calibration needs OpenCV's calibrators

    if method == "robertson":
        calib = cv2.createCalibrateRobertson()
    elif method == "debevec":
        calib = cv2.createCalibrateDebevec()
    else:
        raise ValueError(f"response method {method!r}: choose from {', '.join(METHODS)}")
    out = np.asarray(calib.process(list(images), times.astype(np.float32)), dtype=np.float64)
    if not np.isfinite(out).any():  # Robertson divides by its value at code 128: NaN when unmeasured
        raise ValueError(
            f"response recovery ({method}): the method returned no finite value (a code it normalises "
            "at was never measured); use more exposures or --method debevec"
        )
    return out.reshape(LEVELS, -1)


def _normalise(g: np.ndarray, norm_code: int) -> np.ndarray:
    ref = g[norm_code]
    ok = np.isfinite(ref) & (ref > 0)
    out = np.full_like(g, np.nan)
    out[:, ok] = g[:, ok] / ref[ok]
    return out


def _fill(g: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Monotone fill outside the valid codes: interpolation between valid neighbours, 0 at code 0,
    linear extrapolation of the last two valid codes towards 255."""
    z = np.arange(LEVELS, dtype=np.float64)
    vz = z[valid]
    vg = np.maximum.accumulate(g[valid])
    if vz.size < 2:
        raise ValueError("response recovery: fewer than 2 codes have enough samples")
    out = np.interp(z, np.concatenate([[0.0], vz]), np.concatenate([[0.0], vg]))
    top = z > vz[-1]
    slope = (vg[-1] - vg[-2]) / (vz[-1] - vz[-2])
    out[top] = vg[-1] + max(slope, 0.0) * (z[top] - vz[-1])
    out[valid] = vg
    return np.maximum.accumulate(np.maximum(out, 0.0))


def robertson_weights() -> np.ndarray:
    """OpenCV's Robertson weights w(z) (a Gaussian bump, 0 at codes 0 and 255), LEVELS values."""
    z = np.arange(LEVELS, dtype=np.float64)
    e4 = math.exp(4.0)
    v = z / ((LEVELS - 1) / 4.0) - 2.0
    w = e4 / (e4 - 1.0) * np.exp(-v * v) + 1.0 / (1.0 - e4)
    w[0] = w[-1] = 0.0
    return np.maximum(w, 0.0)


@functools.lru_cache(maxsize=1)
def _knot_basis() -> np.ndarray:
    """Hat functions in ln z through CORRECTION_KNOTS at codes 1..LEVELS-2 ((LEVELS-2) x M)."""
    lz = np.log(np.arange(1, LEVELS - 1, dtype=np.float64))
    lk = np.log(np.asarray(CORRECTION_KNOTS, dtype=np.float64))
    eye = np.eye(lk.size)
    return np.stack([np.interp(lz, lk, eye[m]) for m in range(lk.size)], axis=1)


def mean_preserving(g: np.ndarray, codes: np.ndarray, times: np.ndarray, norm_code: int) -> np.ndarray:
    """g (LEVELS values, normalised) corrected by eq. R3 with the samples `codes` (N exposures x P
    pixels, one channel) at `times` (s); normalised again at `norm_code`. Unchanged when too few
    trusted pixels or level bins constrain the correction."""
    z = np.asarray(codes).reshape(codes.shape[0], -1)
    t = np.asarray(times, dtype=np.float64)[:, None]
    lo, hi = TRUSTED_CODES
    z = z[:, ((z >= lo) & (z <= hi)).sum(axis=0) >= 3].astype(np.intp)
    basis = _knot_basis()
    if z.shape[1] < basis.shape[1]:
        return g
    w = robertson_weights()[z]
    out = np.asarray(g, dtype=np.float64).copy()
    for _ in range(CORRECTION_ITERATIONS):
        e = np.sum(w * t * out[z], axis=0) / np.maximum(np.sum(w * t * t, axis=0), 1e-300)
        x = e[None, :] * t
        lx = np.log2(x)
        b = np.floor((lx - lx.min()) * LEVEL_BINS_PER_STOP).astype(np.intp).ravel()
        nb = int(b.max()) + 1
        zr = z.ravel()
        cnt = np.bincount(b * LEVELS + zr, minlength=nb * LEVELS).reshape(nb, LEVELS).astype(np.float64)
        sat = zr == LEVELS - 1
        xs = np.bincount(b, np.where(sat, 0.0, x.ravel()), minlength=nb)
        n = cnt[:, : LEVELS - 1].sum(axis=1)  # unsaturated samples per bin
        clipped = (cnt[:, 0] + cnt[:, -1]) / np.maximum(cnt.sum(axis=1), 1.0)
        use = (n > 0) & (clipped <= MAX_CLIPPED)
        if int(use.sum()) < 2 * basis.shape[1]:
            return np.asarray(g, dtype=np.float64)
        a = cnt[use, 1 : LEVELS - 1] / n[use, None]  # code fractions per bin (code 0: g = 0)
        xb = xs[use] / n[use]
        sw = np.sqrt(n[use]) / xb  # relative residuals, weighted by the bin's samples
        jac = (a * out[1 : LEVELS - 1]) @ basis
        resid = xb - a @ out[1 : LEVELS - 1]
        beta = np.linalg.lstsq(jac * sw[:, None], resid * sw, rcond=None)[0]
        out[1 : LEVELS - 1] *= np.exp(basis @ beta)
        out = np.maximum.accumulate(np.maximum(out, 0.0))
        out /= out[norm_code]
    return out


def recover_response(
    images: Sequence[np.ndarray],
    exposures_s: Sequence[float],
    method: str = "robertson",
    subsets: int = 8,
    norm_code: int = NORM_CODE,
    correct: bool = True,
) -> ResponseCurve:
    """Inverse response of 8-bit frames `images` (grey H x W or H x W x 3) taken at `exposures_s`
    (s) of a static scene; uncertainty by eq. R2 with `subsets` column subsets (>= 2); correct:
    apply eq. R3 (False: OpenCV's curve as it is, for comparison; bench/bench_response.py)."""
    if len(images) != len(exposures_s) or len(images) < 2:
        raise ValueError(
            f"response recovery needs >= 2 frames with one exposure each "
            f"(got {len(images)} frames, {len(exposures_s)} exposures)"
        )
    times = np.asarray(exposures_s, dtype=np.float64)
    if not np.all(np.isfinite(times) & (times > 0)) or np.unique(times).size < 2:
        raise ValueError(f"response recovery: exposures must be positive, finite and not all equal ({times})")
    if subsets < 2:
        raise ValueError(f"response recovery: subsets must be >= 2 (got {subsets})")
    grey = np.asarray(images[0]).ndim == 2
    bgr = [_as_bgr(im) for im in images]
    shape = bgr[0].shape
    if any(im.shape != shape for im in bgr):
        raise ValueError("response recovery: frames differ in shape")
    if shape[1] < 2 * subsets:
        raise ValueError(f"response recovery: frames of {shape[1]} columns cannot be split {subsets} ways")
    n_ch = 1 if grey else 3
    raw_full = _run(method, bgr, times)[:, :n_ch]
    raw_parts = np.stack(
        [
            _run(method, [np.ascontiguousarray(im[:, j::subsets]) for im in bgr], times)[:, :n_ch]
            for j in range(subsets)
        ]
    )
    stack = np.stack(bgr)
    samples = np.stack([np.bincount(stack[..., c].ravel(), minlength=LEVELS) for c in range(n_ch)], axis=1)
    usable = (
        np.all(np.isfinite(raw_parts) & (raw_parts > 0), axis=(0, 2))
        & np.all(np.isfinite(raw_full) & (raw_full > 0), axis=1)
        & np.all(samples >= MIN_SAMPLES, axis=1)
    )
    usable[0] = usable[-1] = False
    if not usable.any():
        raise ValueError("response recovery: no code is measured in every pixel subset; widen the bracket")
    candidates = np.flatnonzero(usable)
    norm_code = int(candidates[np.argmin(np.abs(candidates - norm_code))])  # nearest measured code
    full = _normalise(raw_full, norm_code)
    parts = np.stack([_normalise(p, norm_code) for p in raw_parts])
    linear = np.empty((LEVELS, n_ch))
    unc = np.empty((LEVELS, n_ch))
    members = np.empty((subsets, LEVELS, n_ch))
    lo_hi = []
    for c in range(n_ch):
        finite = np.all(np.isfinite(parts[:, :, c]), axis=0) & np.isfinite(full[:, c]) & (full[:, c] > 0)
        valid = finite & (samples[:, c] >= MIN_SAMPLES)
        valid[0] = valid[-1] = False  # clipped codes: the value of a clipped pixel is unknown
        if int(valid.sum()) < 2:
            raise ValueError(
                "response recovery: fewer than 2 codes have enough samples; widen the exposure bracket"
            )
        linear[:, c] = _fill(full[:, c], valid)
        for j in range(subsets):
            members[j, :, c] = _fill(parts[j, :, c], valid)
        if correct:
            linear[:, c] = mean_preserving(linear[:, c], stack[..., c], times, norm_code)
            for j in range(subsets):
                members[j, :, c] = mean_preserving(
                    members[j, :, c], stack[:, :, j::subsets, c], times, norm_code
                )
        spread = np.zeros(LEVELS)
        spread[valid] = SUBSET_INFLATION * np.std(members[:, valid, c], axis=0, ddof=1) / np.sqrt(subsets)
        unc[:, c] = np.where(valid, spread, linear[:, c])
        idx = np.flatnonzero(valid)
        lo_hi.append((int(idx[0]), int(idx[-1])))
    lo = max(v[0] for v in lo_hi)
    hi = min(v[1] for v in lo_hi)
    curve = ResponseCurve(
        method,
        linear,
        unc,
        samples,
        (lo, hi),
        [float(t) for t in times],
        norm_code=norm_code,
        members=members,
    )
    curve.coverage = coverage(stack[..., 0], times, curve)
    return curve


def coverage(codes: np.ndarray, times: np.ndarray, curve: ResponseCurve) -> float:
    """Fraction of the exposure levels between the valid codes that the bracket sampled (module
    docstring); codes: N x H x W (channel 0), times: N exposures (s)."""
    g = curve.linear[:, 0]
    lo, hi = curve.valid_codes
    ok = (codes >= lo) & (codes <= hi)
    t = times.reshape(-1, 1, 1)
    num = np.sum(np.where(ok, t * g[codes], 0.0), axis=0)
    den = np.sum(np.where(ok, t * t, 0.0), axis=0)
    seen = den > 0
    if not seen.any() or g[lo] <= 0:
        return 0.0
    e = num[seen] / den[seen]
    levels = np.log2(e[None, :] * times[:, None]).ravel()
    a, b = float(np.log2(g[lo])), float(np.log2(g[hi]))
    n_bins = max(1, int(np.ceil((b - a) / COVERAGE_BIN_STOPS)))
    hist, _ = np.histogram(levels[(levels >= a) & (levels <= b)], bins=n_bins, range=(a, b))
    return float(np.percentile(hist, 5) / max(np.percentile(hist, 95), 1.0))


def write_response(path: Path, curve: ResponseCurve) -> str:
    """Write the response file (JSON; never overwrites); returns its SHA-256."""
    text = json.dumps(curve.to_json(), indent=1, allow_nan=False) + "\n"
    write_new(Path(path), text.encode("utf-8"))
    return sha256_of(Path(path))


def _array(doc: Mapping[str, Any], key: str, name: str) -> np.ndarray:
    values = doc.get(key)
    if not isinstance(values, list) or len(values) != LEVELS:
        raise ValueError(f"{name}: {key} must hold {LEVELS} numbers")
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {key} must hold numbers") from None
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name}: {key} must be finite and non-negative")
    return arr


def parse_response(doc: Any, name: str) -> ResponseCurve:
    """A ResponseCurve from the file's JSON document; ValueError "NAME: key: reason"."""
    if not isinstance(doc, dict) or doc.get("format") != RESPONSE_FORMAT:
        raise ValueError(f"{name}: not a response file (format must be {RESPONSE_FORMAT!r})")
    channels = doc.get("channels")
    if not isinstance(channels, list) or not channels or len(channels) > 4:
        raise ValueError(f"{name}: channels must be a list of 1 to 4 curves")
    lin, unc, smp, mem = [], [], [], []
    for c, ch in enumerate(channels):
        if not isinstance(ch, dict):
            raise ValueError(f"{name}: channels[{c}] must be an object")
        g = _array(ch, "linear", f"{name}: channels[{c}]")
        if np.any(np.diff(g) < 0):
            raise ValueError(f"{name}: channels[{c}].linear must be non-decreasing")
        if g[-1] <= 0:
            raise ValueError(f"{name}: channels[{c}].linear is zero everywhere")
        lin.append(g)
        unc.append(_array(ch, "uncertainty", f"{name}: channels[{c}]"))
        smp.append(_array(ch, "samples", f"{name}: channels[{c}]"))
        if "members" in ch:
            ms = ch["members"]
            if not isinstance(ms, list) or len(ms) < 2:
                raise ValueError(f"{name}: channels[{c}].members must be a list of >= 2 curves")
            mem.append(
                np.stack(
                    [_array({"m": m}, "m", f"{name}: channels[{c}].members[{j}]") for j, m in enumerate(ms)]
                )
            )
    valid = doc.get("valid_codes")
    if (
        not isinstance(valid, list)
        or len(valid) != 2
        or not all(isinstance(v, int) for v in valid)
        or not 0 <= valid[0] < valid[1] < LEVELS
    ):
        raise ValueError(f"{name}: valid_codes must be [lo, hi] with 0 <= lo < hi < {LEVELS}")
    exposures = doc.get("exposures_s") or []
    if mem and (len(mem) != len(lin) or len({m.shape for m in mem}) != 1):
        raise ValueError(f"{name}: every channel needs the same number of members (or none)")
    inflation = doc.get("inflation", SUBSET_INFLATION)
    if not isinstance(inflation, int | float) or not math.isfinite(inflation) or inflation <= 0:
        raise ValueError(f"{name}: inflation must be a positive number")
    return ResponseCurve(
        method=str(doc.get("method", "")),
        linear=np.stack(lin, axis=1),
        uncertainty=np.stack(unc, axis=1),
        samples=np.stack(smp, axis=1).astype(np.int64),
        valid_codes=(int(valid[0]), int(valid[1])),
        exposures_s=[float(t) for t in exposures],
        camera=dict(doc.get("camera") or {}),
        capture=dict(doc.get("capture") or {}),
        norm_code=int(doc.get("norm_code", NORM_CODE)),
        coverage=None if doc.get("coverage") is None else float(doc["coverage"]),
        members=np.stack(mem, axis=2) if mem else None,
        inflation=float(inflation),
    )


def read_response(path: Path) -> tuple[ResponseCurve, str]:
    """(curve, sha256) of a response file; ValueError (bad input) when missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: response file not found")
    return _read_cached(str(path.resolve()), path.stat().st_mtime_ns, path.stat().st_size)


@functools.lru_cache(maxsize=8)
def _read_cached(path: str, mtime_ns: int, size: int) -> tuple[ResponseCurve, str]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a JSON response file ({exc})") from None
    return parse_response(doc, path), sha256_of(Path(path))


def table(curve: ResponseCurve) -> np.ndarray:
    """Code -> linear signal (g_norm of eq. R1), float32, LEVELS x C."""
    return curve.linear.astype(np.float32)
