"""Mean-preserving inverse of an assumed tone curve ("srgb", "gamma") on a stated sensor lattice.

An 8-bit file made from an N-bit sensor quantises twice: the ADC gives integer DN, then the tone
curve T maps each DN's linear signal s(DN) = (DN - black) / (white - black), clipped to [0, 1],
to the code z(DN) = rint(255 T(s(DN))). The plain inverse T^-1(z / 255) is the signal at the
code's centre, not the mean signal of the DNs the code holds. Where a code holds one or a few DNs
the two lattices beat with a period of a few DN, and pixel noise of a DN or two does not average
the beat out: the window mean ripples by a few 1e-3 of the level (sim-wallpaper at 70 deg, code
~9: the png8 window mean sat +0.30 %, 5 sigma, above the same seed's png16 one; over seeds 1-10
the slope's mean pull was +4.1). Where a code holds many DNs the centre reads high by the curve's
convexity (Jensen).

When the frame states its sensor lattice (meta `sensor_black_level`, `sensor_white_level`: the
simulated camera's files, or a camera whose ADC is known) the table starts from the mean over the
DNs each code holds, each DN counted once (a locally flat prior over the lattice):

    A1(z) = mean { s(DN) : z(DN) = z },    DN = 0 .. white (DN below black read as s = 0)     (A1)

For a density p smooth over a code the bins' mean reads high by the slope of the within-code
variance, E[g] - x = E[d Var_z(s) / ds] (the sum over codes of -p' n_z Var_z; for wide codes
Var = w^2 / 12, the Jensen excess T^-1'' dv^2 / 12 of the bin mean, twice the centre's
T^-1'' dv^2 / 24). The table is therefore

    g(z) = A1(z) - mean over the code's DNs of d/ds [Var_z(DN) box-smoothed over +-SMOOTH_DN] (A2)

which is A1 where codes hold at most a DN or two evenly (sRGB's linear segment, the dark codes
of a power law) and the bins' mean minus the rounding's excess where codes are wide: eq. R3's
condition (analysis.radiometry.response) to leading order, by construction.
Measured (tests/analysis/test_assumed_response.py): textured dark windows within 6.3e-4 of
their level from sRGB code 8 up (plain inverse: 5.9e-3), but up to +0.28 % at codes 5-7, where
codes hold one or two DNs and the noise barely spans one. Slope against the same seeds' png16
slope (bench/bench_png8.py, run notes in docs/decisions.md): -0.51 sigma on sim-wallpaper,
where the centre inverse gave +3.8 sigma.
Codes no DN gives keep T^-1(z / 255). Pixels clipped at code 0 (below black) stay
unrecoverable: the window's black fraction flags them (analysis.window).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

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
    """Eqs. A1-A2: the 256-entry code -> linear signal table (s in [0, 1]) of a sensor with DN
    0 .. white and the given black level under the encoding T; codes that no DN produces keep
    `fallback` (T^-1 at the code centre)."""
    dn = np.arange(white + 1, dtype=np.float64)
    s = np.clip((dn - black) / float(white - black), 0.0, 1.0)
    code = np.rint(255.0 * encode(s)).astype(np.intp)
    n = np.bincount(code, minlength=256)[:256]
    total = np.bincount(code, s, minlength=256)[:256]
    means = np.where(n > 0, total / np.maximum(n, 1), fallback)
    # eq. A2: minus the slope of the within-code variance (smoothed over SMOOTH_DN either side)
    var = np.bincount(code, s * s, minlength=256)[:256] / np.maximum(n, 1) - means**2
    per_dn = np.maximum(var, 0.0)[code]
    kernel = np.ones(2 * SMOOTH_DN + 1) / (2 * SMOOTH_DN + 1)
    smooth = np.convolve(np.pad(per_dn, SMOOTH_DN, mode="edge"), kernel, mode="valid")
    slope = np.gradient(smooth) * float(white - black)  # d/ds, one DN = 1 / (white - black)
    inside = (s > 0.0) & (s < 1.0)  # clipped DNs (below black, at full scale) carry no slope
    shift = np.bincount(code, np.where(inside, slope, 0.0), minlength=256)[:256] / np.maximum(n, 1)
    return np.maximum(means - shift, 0.0)


SMOOTH_DN = 4  # half-width (DN) of the box smoothing the within-code variance in eq. A2


def sensor_lattice(meta: Mapping[str, Any]) -> tuple[int, int] | None:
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


# Below this 8-bit code the inverse of an assumed curve is not trusted to the windows' own error:
# eqs. A1-A2 keep textured windows within 6.3e-4 of their level from code 8 up but read up to
# +0.28 % high at codes 5-7 (tests/analysis/test_assumed_response.py, measured), where a code holds
# one or two DNs and the noise barely spans one; the centre inverse is worse still there.
DARK_CODE = 8.0


def window_code(level: float, response: str, gamma: float) -> float | None:
    """The 8-bit code (0-255, fractional) at which a window of linear signal `level` (full-scale
    units, exposure and gain not divided out) sits under the assumed curve, or None where the
    curve's forward direction is not stated ("lut", a response file)."""
    encode = forward_curve(response, gamma)
    if encode is None or not np.isfinite(level):
        return None
    return float(255.0 * encode(np.asarray([max(level, 0.0)]))[0])


def dark_code_warning(codes: Mapping[float, float]) -> str | None:
    """One warning line naming the angles (deg) whose window sits below DARK_CODE, or None.
    codes: angle (deg) -> the window's 8-bit code (`window_code`)."""
    dark = {a: z for a, z in codes.items() if z < DARK_CODE}
    if not dark:
        return None
    where = ", ".join(f"{a:g} deg (code {z:.1f})" for a, z in sorted(dark.items()))
    return (
        f"8-bit windows below code {DARK_CODE:g}: {where}; the assumed curve's inverse reads such "
        "dark windows up to +0.3 % high (eqs. A1-A2, measured), more than their standard error "
        "may say: a longer exposure or a bracket avoids it"
    )
