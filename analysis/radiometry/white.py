"""Absolute reflectance factor against a white reflectance standard.

A white-reference visit shows a Lambertian standard of certified reflectance factor R_w (standard
uncertainty u_w) in the sample's place at stage angle theta_w; the light is collimated, so the
standard's radiance is proportional to R_w cos(theta_w) and a perfect diffuser's at the sample's
angle theta to cos(theta). The sample's reflectance factor (ASTM E1392 / E2387 convention: the
ratio to a perfect diffuser in the same geometry) and its BRDF are

    RF(theta) = L(theta) / L_w * R_w * cos(theta_w) / cos(theta),   f_r = RF / pi  (sr^-1)    (W1)
    u_RF / RF = sqrt((u_L / L)^2 + (u_Lw / L_w)^2 + (u_w / R_w)^2)                           (W2)

with L, u_L the angle's window radiance and its standard error (flat-corrected, drift-corrected)
and L_w, u_Lw the inverse-variance mean of the valid white visits. The L_w and R_w terms are
common to every angle: the factors' errors are correlated (the normalised curve does not carry
them). Angles with cos(theta) < MIN_COS (grazing) or invalid windows get no factor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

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


def reflectance_factors(
    rows: Sequence[Any],
    white_mean: float,
    white_se: float,
    white_angle_deg: float,
    reflectance: float,
    reflectance_u: float,
) -> list[dict[str, Any]]:
    """Eqs. W1-W2 for each measurement row (angle_deg, measured_deg, radiance, radiance_stderr,
    valid): one dict per row with reflectance_factor, stderr, ci95, brdf_sr (None where undefined)."""
    cos_w = math.cos(math.radians(white_angle_deg))
    if cos_w < MIN_COS:
        raise ValueError(f"white reference at {white_angle_deg:g} deg is too grazing (cos < {MIN_COS})")
    out = []
    for m in rows:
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
            reason="",
        )
        out.append(item)
    return out
