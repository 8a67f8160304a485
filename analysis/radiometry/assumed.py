"""Mean-preserving inverse of an assumed tone curve ("srgb", "gamma") on a stated sensor lattice.

An 8-bit file made from an N-bit sensor quantises twice: the ADC gives integer DN, then the tone
curve T maps each DN's linear signal s(DN) = (DN - black) / (white - black), clipped to [0, 1],
to the code z(DN) = rint(255 T(s(DN))). The plain inverse g(z) = T^-1(z / 255) is the signal at
the code's centre, not the mean signal of the DNs the code holds. Where a code holds one or two
DNs (the dark codes: sRGB's linear segment has 1.22 DN per code on a 12-bit sensor) the two
lattices beat with a period of a few DN, and pixel noise of about a DN does not average the beat
out: E[g(z) | x] - x is a ripple of +-0.3 % of the level at code 9 (sim-wallpaper, 70 deg, where
the png8 window mean sat +0.30 % = 5 sigma above the same seed's png16 one). Where a code holds
many DNs (the bright codes) the centre is off the bins' mean by the curve's convexity (Jensen).

When the frame states its sensor lattice (meta `sensor_black_level`, `sensor_white_level`: the
simulated camera's files, or a camera whose ADC is known) the inverse is the mean over the DNs
each code holds, each DN counted once (a locally flat prior over the lattice):

    g(z) = mean { s(DN) : z(DN) = z },    DN = 0 .. white (DN below black read as s = 0)      (A1)

With noise wider than a DN the average of eq. A1 over a pixel's noise is its level to second
order in the density's curvature (eq. R3's condition, analysis.radiometry.response, met by
construction instead of fitted). Codes no DN gives keep T^-1(z / 255). Pixels clipped at code 0
(below black) stay unrecoverable: the window's black fraction flags them (analysis.window).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def srgb_encode(s: np.ndarray) -> np.ndarray:
    """sRGB opto-electronic transfer (IEC 61966-2-1, eq. E1 of sim.encode) on s in [0, 1]."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return np.where(s <= 0.0031308, 12.92 * s, 1.055 * np.power(s, 1.0 / 2.4) - 0.055)


def forward_curve(response: str, gamma: float) -> Callable[[np.ndarray], np.ndarray] | None:
    """The assumed encoding T(s) in [0, 1] of an 8-bit response name, or None where the curve's
    forward direction is not stated (a lookup table of code -> linear values, a recovered file)."""
    if response == "srgb":
        return srgb_encode
    if response == "gamma":
        return lambda s: np.power(np.clip(s, 0.0, 1.0), 1.0 / gamma)
    if response == "linear":
        return lambda s: np.clip(s, 0.0, 1.0)
    return None


def lattice_means(encode: Callable[[np.ndarray], np.ndarray], black: int, white: int,
                  fallback: np.ndarray) -> np.ndarray:
    """Eq. A1: the 256-entry code -> mean linear signal table of a sensor with DN 0 .. white and
    the given black level; codes that no DN produces keep `fallback` (T^-1 at the code centre)."""
    dn = np.arange(white + 1, dtype=np.float64)
    s = np.clip((dn - black) / float(white - black), 0.0, 1.0)
    code = np.rint(255.0 * encode(s)).astype(np.intp)
    n = np.bincount(code, minlength=256)[:256]
    total = np.bincount(code, s, minlength=256)[:256]
    return np.where(n > 0, total / np.maximum(n, 1), fallback)


def sensor_lattice(meta: dict | object) -> tuple[int, int] | None:
    """(black, white) DN of the sensor behind an 8-bit file when its metadata states them (and
    they make a lattice finer than the file: white - black >= 255), else None."""
    get = getattr(meta, "get", None)
    if get is None:
        return None
    black, white = get("sensor_black_level"), get("sensor_white_level")
    if black is None or white is None:
        return None
    try:
        b, w = int(black), int(white)
    except (TypeError, ValueError):
        return None
    if b < 0 or w - b < 255 or w > 2**20:
        return None
    return b, w
