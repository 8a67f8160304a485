"""Absolute reflectance factor against a white reflectance standard.

A white-reference visit shows a Lambertian standard of certified reflectance factor R_w (standard
uncertainty u_w) in the sample's place at stage angle theta_w; the light is collimated, so the
standard's radiance is proportional to R_w cos(theta_w) and a perfect diffuser's at the sample's
angle theta to cos(theta). The sample's reflectance factor (ASTM E1392 / E2387 convention: the
ratio to a perfect diffuser in the same geometry) and its BRDF are

    RF(theta) = L(theta) / L_w(t) * R_w * cos(theta_w) / cos(theta),   f_r = RF / pi  (sr^-1)  (W1)
    u_RF / RF = sqrt((u_L / L)^2 + (u_Lw(t) / L_w(t))^2 + (u_w / R_w)^2)                      (W2)

with L, u_L the angle's window radiance and its standard error (flat-corrected, drift-corrected)
and L_w(t), u_Lw(t) the standard's radiance at the time t the angle was measured. The lamp drifts,
so the standard is visited more than once (`plan.white_reference.before`, `every`) and L_w is
interpolated linearly in time between the visits i, i + 1 around t (`WhiteLevel`):

    L_w(t) = (1 - a) L_i + a L_{i+1},  u_Lw(t)^2 = (1 - a)^2 u_i^2 + a^2 u_{i+1}^2,
    a = (t - t_i) / (t_{i+1} - t_i)                                                          (W3)

held at the first / last visit outside them. The drift the visits show, L_last / L_first - 1 with
its standard error, is reported (per minute too). With one visit, or `drift = "none"`, L_w is
the inverse-variance mean of the visits at every t (no drift correction). When the session's own
drift correction (references or a return sweep, analysis.normalise) already brought every L to
the lamp level of its time t0, the visits are brought there by the same factor and combined.
The L_w and R_w terms are common to every angle: the factors' errors are correlated (the
normalised curve does not carry them). Angles with cos(theta) < MIN_COS (grazing) or invalid
windows get no factor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Z95 = 1.959963984540054
MIN_COS = 0.05


def white_radiance(means: Sequence[float], stderrs: Sequence[float]) -> tuple[float, float]:
    """Inverse-variance mean and standard error of the white visits' window radiances."""
    pairs = [(m, s) for m, s in zip(means, stderrs, strict=True) if s > 0 and math.isfinite(m) and m > 0]
    if not pairs:
        raise ValueError("white reference: no valid white-reference visit (window radiance and error)")
    w = [1.0 / (s * s) for _, s in pairs]
    mean = sum(wi * m for wi, (m, _) in zip(w, pairs, strict=True)) / sum(w)
    return mean, math.sqrt(1.0 / sum(w))


@dataclass(frozen=True)
class WhiteLevel:
    """The standard's radiance against time (eq. W3): visit times (s), radiances, standard errors;
    `interpolate` False for a level constant in time (the visits' inverse-variance mean)."""

    times: tuple[float, ...]
    means: tuple[float, ...]
    stderrs: tuple[float, ...]
    interpolate: bool = True

    def at(self, t: float | None) -> tuple[float, float]:
        """(L_w(t), u_Lw(t)) by eq. W3; the visits' mean when t is None or not interpolating."""
        if not self.interpolate or t is None or len(self.times) < 2:
            return white_radiance(self.means, self.stderrs)
        ts = np.asarray(self.times)
        i = int(np.clip(np.searchsorted(ts, t) - 1, 0, ts.size - 2))
        a = float(np.clip((t - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)) if ts[i + 1] > ts[i] else 0.0
        mean = (1 - a) * self.means[i] + a * self.means[i + 1]
        se = math.hypot((1 - a) * self.stderrs[i], a * self.stderrs[i + 1])
        return mean, se

    def drift(self) -> dict[str, Any] | None:
        """The drift between the first and last visits: relative change, per minute, their standard
        errors; None with fewer than two visits."""
        if len(self.times) < 2 or self.times[-1] <= self.times[0]:
            return None
        r = self.means[-1] / self.means[0]
        u = r * math.hypot(self.stderrs[-1] / self.means[-1], self.stderrs[0] / self.means[0])
        minutes = (self.times[-1] - self.times[0]) / 60.0
        return {
            "relative_change": r - 1.0,
            "stderr": u,
            "per_minute": (r - 1.0) / minutes,
            "per_minute_stderr": u / minutes,
            "span_s": self.times[-1] - self.times[0],
            "corrected": self.interpolate,
        }


def white_level(
    times: Sequence[float | None], means: Sequence[float], stderrs: Sequence[float], interpolate: bool = True
) -> WhiteLevel:
    """The WhiteLevel of the valid white visits (time order); visits without a time are combined
    into one level (no interpolation)."""
    rows = [
        (t, m, s)
        for t, m, s in zip(times, means, stderrs, strict=True)
        if s > 0 and math.isfinite(m) and m > 0
    ]
    if not rows:
        raise ValueError("white reference: no valid white-reference visit (window radiance and error)")
    timed = all(t is not None for t, _, _ in rows)
    rows.sort(key=lambda r: r[0] if r[0] is not None else 0.0)
    return WhiteLevel(
        tuple(float(t) if t is not None else 0.0 for t, _, _ in rows),
        tuple(m for _, m, _ in rows),
        tuple(s for _, _, s in rows),
        interpolate and timed and len(rows) >= 2,
    )


def reflectance_factors(
    rows: Sequence[Any],
    white: WhiteLevel | tuple[float, float],
    white_angle_deg: float,
    reflectance: float,
    reflectance_u: float,
    times: Sequence[float | None] | None = None,
) -> list[dict[str, Any]]:
    """Eqs. W1-W3 for each measurement row (angle_deg, measured_deg, radiance, radiance_stderr,
    valid) measured at `times` (s; None: the white level's mean): one dict per row with
    reflectance_factor, stderr, ci95, brdf_sr, white_radiance (None where undefined). white: a
    WhiteLevel, or a constant (L_w, u_Lw)."""
    cos_w = math.cos(math.radians(white_angle_deg))
    if cos_w < MIN_COS:
        raise ValueError(f"white reference at {white_angle_deg:g} deg is too grazing (cos < {MIN_COS})")
    out = []
    for i, m in enumerate(rows):
        t = None if times is None else times[i]
        white_mean, white_se = white.at(t) if isinstance(white, WhiteLevel) else white
        theta = float(m.measured_deg)
        c = math.cos(math.radians(min(abs(theta), 90.0)))
        item: dict[str, Any] = {"angle_deg": float(m.angle_deg), "measured_deg": theta}
        if not m.valid or c < MIN_COS or m.radiance <= 0:
            item.update(
                reflectance_factor=None,
                stderr=None,
                ci95=None,
                brdf_sr=None,
                reason=m.reason if not m.valid else "grazing or dark: no factor",
            )
            out.append(item)
            continue
        rf = m.radiance / white_mean * reflectance * cos_w / c
        rel = math.sqrt(
            (m.radiance_stderr / m.radiance) ** 2
            + (white_se / white_mean) ** 2
            + (reflectance_u / reflectance) ** 2
        )
        se = rf * rel
        item.update(
            reflectance_factor=rf,
            stderr=se,
            ci95=[rf - Z95 * se, rf + Z95 * se],
            brdf_sr=rf / math.pi,
            white_radiance=white_mean,
            reason="",
        )
        out.append(item)
    return out
