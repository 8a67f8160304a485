"""The sensor model: expected photo-electron rate (e-/s) -> digital numbers (DN).

Per pixel, with exposure t (s), camera gain g (linear) and the sensor parameters of SensorConfig:

    lambda = R t (1 + PRNU_ij) + D t                       mean collected charge (e-)         (N1)
    e      = Poisson(lambda) + read_noise * z + DSNU_ij     z ~ N(0, 1)                        (N2)
    e      = min(e, full_well)                              full-well saturation
    DN     = clip(round(e * g / gain_e_per_dn) + black_level, 0, 2**bit_depth - 1)             (N3)

PRNU_ij (relative, rms `prnu`) and DSNU_ij (e-, rms `dsnu_e`, an exposure-independent offset) are
fixed patterns: drawn once per sensor from the scene seed, identical in every frame. The expected
photon-transfer curve is therefore (EMVA 1288 form, used by the tests)

    var(DN) = (g / gain_e_per_dn)^2 (lambda + read_noise^2) + 1/12        (temporal noise)    (N4)

Vignetting (`vignetting` = v, the relative fall-off at the frame corner): the collected charge of
eq. N1 is multiplied by the cos^4 law of a lens of focal length f (pixels)

    V(r) = cos^4(atan(r / f)) = (1 + (r / f)^2)^-2,   (r_c / f)^2 = (1 - v)^-1/2 - 1          (V1)

with r the distance of a pixel centre from the frame centre and r_c the half diagonal, so that
V(r_c) = 1 - v. It is folded into the PRNU map (a fixed per-pixel gain); the sub-electron background
drawn from the Poisson table is not vignetted (as with PRNU, at most v * lambda_bg e- in the mean).

Tone curve (`response`, `tone_table`): the file's code is C(s) quantised to the file's depth, with
s = (DN - black) / (white - black) clipped to [0, 1] and C the configured curve:

    linear: C(s) = s;  srgb: eq. E1 of sim/encode.py;  gamma G: C(s) = s^(1/G);
    curve [c_0 .. c_{n-1}]: C piecewise linear through (k / (n - 1), c_k)                     (T1)

How the noise is drawn (the fast part; the error each approximation costs is in bench_render):
- z comes from a 65 536-entry inverse-normal table indexed by uniform 16-bit integers (one table
  look-up instead of a Ziggurat draw, several times faster here). The table holds the midpoint
  quantiles, rescaled to unit variance; its tails stop at +/-4.17 sigma (probability 3e-5 lost).
- Pixels with lambda >= LAMBDA_EXACT: shot and read noise in one draw with the Cornish-Fisher
  correction that gives the Poisson third cumulant exactly:
      e = lambda + sigma z + lambda (z^2 - 1) / (6 sigma^2),   sigma^2 = lambda + read_noise^2.
- Pixels with lambda < LAMBDA_EXACT: exact Poisson draws (numpy) plus read_noise * z.
- The background of a sparse `Radiance` (a constant rate, typically a fraction of an electron) is
  drawn from the exact quantile table of Poisson(lambda_bg) convolved with N(0, read_noise^2),
  again by one 16-bit look-up per pixel; PRNU is not applied to this tiny signal (error at most
  prnu * lambda_bg electrons in the mean).
"""

from __future__ import annotations

import functools

import numpy as np

from sim.config import CurveResponse, GammaResponse, Response, SensorConfig
from sim.render import Radiance

LAMBDA_EXACT = 20.0  # e-: below it shot noise is drawn exactly from Poisson
LUT_BITS = 16
_FPN_STREAM = 0xF1ED
_NOISE_STREAM = 0x5407


@functools.lru_cache(maxsize=1)
def gaussian_table() -> np.ndarray:
    """Midpoint quantiles of N(0, 1) at probabilities (k + 1/2) / 2**16, rescaled to unit variance."""
    from scipy.special import ndtri

    p = (np.arange(2**LUT_BITS) + 0.5) / 2**LUT_BITS
    z = ndtri(p)
    z -= z.mean()
    z /= np.sqrt(np.mean(z * z))
    return z.astype(np.float32)


@functools.lru_cache(maxsize=32)
def poisson_gauss_table(lam: float, read_noise: float) -> np.ndarray:
    """Midpoint quantiles of Poisson(lam) + N(0, read_noise^2) (e-), 2**16 entries, float32."""
    from scipy.special import gammaln, ndtr

    p = (np.arange(2**LUT_BITS) + 0.5) / 2**LUT_BITS
    kmax = int(np.ceil(lam + 12.0 * np.sqrt(lam) + 12.0))
    k = np.arange(kmax + 1, dtype=float)
    if lam > 0.0:
        logpmf = k * np.log(lam) - lam - gammaln(k + 1.0)
    else:
        logpmf = np.where(k == 0, 0.0, -np.inf)
    pmf = np.exp(logpmf)
    pmf /= pmf.sum()
    if read_noise < 0.01:  # read noise negligible (< 1e-4 e^2): the discrete Poisson quantiles
        cdf = np.cumsum(pmf)
        idx = np.minimum(np.searchsorted(cdf, p), kmax)
        return k[idx].astype(np.float32)
    dx = read_noise / 10.0
    x = np.arange(-8.0 * read_noise, kmax + 8.0 * read_noise + dx, dx)
    keep = pmf > 1e-18
    cdf = ndtr((x[:, None] - k[None, keep]) / read_noise) @ pmf[keep]
    cdf = np.maximum.accumulate(cdf)
    return np.interp(p, cdf, x).astype(np.float32)


def tone_curve(response: Response | None, s: np.ndarray) -> np.ndarray:
    """C(s) of eq. T1 for linear signal s in [0, 1] (clipped); None and "linear" are the identity."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    if response is None or response == "linear":
        return s
    if response == "srgb":
        return np.where(s <= 0.0031308, 12.92 * s, 1.055 * np.power(s, 1.0 / 2.4) - 0.055)
    if isinstance(response, GammaResponse):
        return np.power(s, 1.0 / response.gamma)
    if isinstance(response, CurveResponse):
        knots = np.linspace(0.0, 1.0, len(response.curve))
        return np.interp(s, knots, np.asarray(response.curve, dtype=np.float64))
    raise ValueError(f"scene.sensor.response: unknown response {response!r}")


def tone_table(response: Response | None, bit_depth: int, black_level: int, out_bits: int) -> np.ndarray:
    """File code (uint8 for out_bits 8, else uint16) of every sensor DN 0 .. 2**bit_depth - 1 (T1)."""
    white = 2**bit_depth - 1
    dn = np.arange(white + 1, dtype=np.float64)
    s = (dn - black_level) / float(white - black_level)
    full = 2**out_bits - 1
    code = np.rint(full * tone_curve(response, s))
    return code.astype(np.uint8 if out_bits == 8 else np.uint16)


def code_means(response: Response | None, bit_depth: int, black_level: int, out_bits: int = 8) -> np.ndarray:
    """The exact inverse response of the file's codes: for each code, the mean linear signal s of
    eq. T1 over the sensor DNs that give it (each DN counted once; DNs below black read as s = 0),
    0 for codes no DN gives (2**out_bits values). With noise wider than a DN this is the level whose
    average a code stands for, the quantity a recovered response estimates (analysis.radiometry)."""
    table = tone_table(response, bit_depth, black_level, out_bits).astype(np.intp)
    white = 2**bit_depth - 1
    s = np.clip((np.arange(white + 1, dtype=np.float64) - black_level) / float(white - black_level), 0.0, 1.0)
    n = np.bincount(table, minlength=2**out_bits)
    total = np.bincount(table, s, minlength=2**out_bits)
    return np.divide(total, n, out=np.zeros(2**out_bits), where=n > 0)


def vignetting_map(shape: tuple[int, int], fall_off: float) -> np.ndarray:
    """V(r) of eq. V1 at every pixel centre (float32, H x W); all ones when fall_off is 0."""
    h, w = shape
    if fall_off <= 0.0:
        return np.ones(shape, dtype=np.float32)
    k2 = (1.0 - fall_off) ** -0.5 - 1.0  # (r_c / f)^2
    rc2 = (0.5 * w) ** 2 + (0.5 * h) ** 2
    y = (np.arange(h, dtype=np.float64) + 0.5 - 0.5 * h) ** 2
    x = (np.arange(w, dtype=np.float64) + 0.5 - 0.5 * w) ** 2
    q = (y[:, None] + x[None, :]) * (k2 / rc2)
    return (1.0 / (1.0 + q) ** 2).astype(np.float32)


def uniform16(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform 16-bit integers (the raw 64-bit output of the generator, split in four)."""
    n = int(np.prod(shape))
    raw = rng.bit_generator.random_raw((n + 3) // 4)
    return np.asarray(raw).view(np.uint16)[:n].reshape(shape)


def normal_draws(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal variates (float32) from the 2**16-entry quantile table."""
    return np.take(gaussian_table(), uniform16(rng, shape))


class Sensor:
    """A sensor with its fixed patterns; `expose` turns a rendered frame into DN (eqs. N1-N3)."""

    def __init__(self, cfg: SensorConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.seed = int(seed)
        self.max_dn = 2**cfg.bit_depth - 1
        self._prnu: np.ndarray | None = None
        self._dsnu: np.ndarray | None = None
        self._cache: dict[tuple[str, float], np.ndarray] = {}
        self._buffers: dict[tuple[int, ...], tuple[np.ndarray, ...]] = {}

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return (self.cfg.height, self.cfg.width)

    def fixed_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """(1 + PRNU, DSNU in e-) maps, float32, drawn once from the seed."""
        if self._prnu is None or self._dsnu is None:
            rng = np.random.default_rng([self.seed & 0xFFFFFFFF, _FPN_STREAM])
            prnu = rng.standard_normal(self.shape, dtype=np.float32)
            prnu *= np.float32(self.cfg.prnu)
            prnu += np.float32(1.0)
            if self.cfg.vignetting > 0.0:
                prnu *= vignetting_map(self.shape, self.cfg.vignetting)
            dsnu = rng.standard_normal(self.shape, dtype=np.float32)
            dsnu *= np.float32(self.cfg.dsnu_e)
            self._prnu, self._dsnu = prnu, dsnu
        return self._prnu, self._dsnu

    def _cached(self, kind: str, value: float) -> np.ndarray:
        """t (1 + PRNU) for kind "t", G DSNU + black + 1/2 (DN) for kind "off"; one of each kept."""
        key = (kind, float(value))
        hit = self._cache.get(key)
        if hit is None:
            prnu, dsnu = self.fixed_pattern()
            if kind == "t":
                hit = prnu * np.float32(value)
            else:
                hit = dsnu * np.float32(value)
                hit += np.float32(self.cfg.black_level + 0.5)
            for old in [k for k in self._cache if k[0] == kind]:
                del self._cache[old]
            self._cache[key] = hit
        return hit

    def expose(
        self, radiance: Radiance | np.ndarray, exposure_s: float, gain: float, frame_index: int
    ) -> np.ndarray:
        """DN (uint16, H x W) of a frame with rate `radiance` (e-/s) exposed `exposure_s` at `gain`.

        The temporal noise is seeded by (seed, frame_index): the same inputs give the same DN.
        """
        if not (np.isfinite(exposure_s) and exposure_s > 0.0):
            raise ValueError(f"exposure_s must be positive and finite (got {exposure_s!r})")
        if not (np.isfinite(gain) and gain > 0.0):
            raise ValueError(f"gain must be positive and finite (got {gain!r})")
        rng = np.random.default_rng([self.seed & 0xFFFFFFFF, _NOISE_STREAM, int(frame_index)])
        cfg = self.cfg
        t = float(exposure_s)
        G = float(gain) / cfg.gain_e_per_dn
        tprnu, off = self._cached("t", t), self._cached("off", G)
        if not isinstance(radiance, Radiance):
            rate = np.asarray(radiance, dtype=np.float32)
            if rate.shape != self.shape:
                raise ValueError(f"radiance shape {rate.shape} differs from the sensor's {self.shape}")
            if not np.all(np.isfinite(rate)) or np.any(rate < 0):
                raise ValueError("radiance must be finite and non-negative")
            return self._block(rate, tprnu, off, t, G, rng)
        dn = np.empty(self.shape, dtype=np.uint16)
        h, w = self.shape
        if radiance.patch is None:
            win = None
            background = [(slice(0, h), slice(0, w))]
        else:
            ph, pw = radiance.patch.shape
            y0, x0 = radiance.y0, radiance.x0
            win = (slice(y0, y0 + ph), slice(x0, x0 + pw))
            background = [
                (slice(0, y0), slice(0, w)),
                (slice(y0 + ph, h), slice(0, w)),
                (slice(y0, y0 + ph), slice(0, x0)),
                (slice(y0, y0 + ph), slice(x0 + pw, w)),
            ]
        lam_bg = radiance.background * t + cfg.dark_current_e_s * t
        for region in background:
            rh = region[0].stop - region[0].start
            rw = region[1].stop - region[1].start
            if rh <= 0 or rw <= 0:
                continue
            if lam_bg < LAMBDA_EXACT:
                table = self._background_table(lam_bg, G)
                y = np.take(table, uniform16(rng, (rh, rw)))
                y += off[region]
                dn[region] = self._adc(y)
            else:
                rate = np.full((rh, rw), radiance.background, dtype=np.float32)
                dn[region] = self._block(rate, tprnu[region], off[region], t, G, rng)
        if win is not None:
            dn[win] = self._block(radiance.patch, tprnu[win], off[win], t, G, rng)
        return dn

    def _background_table(self, lam: float, G: float) -> np.ndarray:
        key = (f"bg{G!r}", round(lam, 12))
        hit = self._cache.get(key)
        if hit is None:
            table = poisson_gauss_table(round(lam, 12), float(self.cfg.read_noise_e))
            hit = np.minimum(table, np.float32(self.cfg.full_well_e)) * np.float32(G)
            for old in [k for k in self._cache if k[0].startswith("bg")]:
                del self._cache[old]
            self._cache[key] = hit
        return hit

    def _adc(self, y: np.ndarray) -> np.ndarray:
        """Clip DN + 1/2 to the ADC range and truncate (= round half up, eq. N3)."""
        np.clip(y, 0.0, float(self.max_dn), out=y)
        return y.astype(np.uint16)

    def _scratch(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Three float32 work arrays of `shape`, reused between frames (no page faults per frame)."""
        bufs = self._buffers.get(shape)
        if bufs is None:
            bufs = tuple(np.empty(shape, dtype=np.float32) for _ in range(3))
            if len(self._buffers) > 8:
                self._buffers.clear()
            self._buffers[shape] = bufs
        return bufs

    def _block(
        self,
        rate: np.ndarray,
        tprnu: np.ndarray,
        off: np.ndarray,
        t: float,
        G: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Eqs. N1-N3 for a block of pixels with rates `rate` (e-/s): DN (uint16)."""
        cfg = self.cfg
        lam, var, e = self._scratch(rate.shape)
        np.multiply(rate, tprnu, out=lam)
        lam += np.float32(cfg.dark_current_e_s * t)
        np.add(lam, np.float32(cfg.read_noise_e**2 + 1e-30), out=var)
        z = normal_draws(rng, lam.shape)
        np.multiply(z, z, out=e)
        e -= np.float32(1.0)
        e *= lam
        e /= var  # Cornish-Fisher: lambda (z^2 - 1) / (6 sigma^2), the 1/6 applied below
        e *= np.float32(1.0 / 6.0)
        np.sqrt(var, out=var)
        var *= z
        e += var
        e += lam
        if lam.size and float(lam.min()) < LAMBDA_EXACT:
            low = lam < LAMBDA_EXACT
            shot = rng.poisson(lam[low].astype(np.float64)).astype(np.float32)
            e[low] = shot + np.float32(cfg.read_noise_e) * z[low]
        np.minimum(e, np.float32(cfg.full_well_e), out=e)
        e *= np.float32(G)
        e += off
        return self._adc(e)
