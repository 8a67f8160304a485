"""Two-image slope estimate (models.md, the paper's reference [6]) from the co-located V-H
very-rough model (Eq. 6): ln(I1/I2) = ln(cos t2 / cos t1) - (tan^2 t1 - tan^2 t2) / (4 m^2), so

    m^2 = (tan^2 t1 - tan^2 t2) / (4 ln(cos t2 I2 / (cos t1 I1)))
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .geometry import cosd, sind


def slope_from_two_images(theta1_deg: float, theta2_deg: float, i1: float, i2: float) -> float:
    """RMS slope m = sigma/T from two co-located mean intensities i1, i2 (any common scale) at
    incidence angles theta1 != theta2 in [0, 90) degrees. Raises ValueError when the inputs are
    invalid or inconsistent with Eq. 6 (m^2 would not be positive)."""
    for name, t in (("theta1_deg", theta1_deg), ("theta2_deg", theta2_deg)):
        if not (math.isfinite(t) and 0.0 <= t < 90.0):
            raise ValueError(f"{name} must be in [0, 90) degrees (got {t!r})")
    for name, v in (("i1", i1), ("i2", i2)):
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"{name} must be a finite intensity > 0 (got {v!r})")
    if theta1_deg == theta2_deg:
        raise ValueError("theta1_deg and theta2_deg must differ")
    c1, c2 = float(cosd(theta1_deg)), float(cosd(theta2_deg))
    t1, t2 = float(sind(theta1_deg)) / c1, float(sind(theta2_deg)) / c2
    num = (t1 - t2) * (t1 + t2)
    den = 4.0 * (math.log(c2 / c1) + math.log(i2) - math.log(i1))
    m2 = num / den if den != 0.0 else math.inf
    if not (m2 > 0.0 and math.isfinite(m2)):
        raise ValueError(
            f"intensities i1={i1!r}, i2={i2!r} at {theta1_deg!r}/{theta2_deg!r} deg are inconsistent with "
            "the V-H very-rough model (Eq. 6): the slope estimate is not a positive number"
        )
    return math.sqrt(m2)


def slope_estimate(angles_deg: Any, values: Any) -> float | None:
    """Median two-image slope estimate over the pairs (smallest angle, theta_k) of a co-located
    curve, using the angles below 85 deg whose value lies in [0.05, 0.95] of the first; None when
    no pair gives one (e.g. the curve does not fall as Eq. 6 does). The pairs are evaluated at once
    with the formula of `slope_from_two_images`."""
    a = np.asarray(angles_deg, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if a.size < 2:
        return None
    i0 = int(np.argmin(a))
    v0, a0 = float(v[i0]), float(a[i0])
    if not (v0 > 0 and math.isfinite(v0) and 0.0 <= a0 < 90.0):
        return None
    use = (np.arange(a.size) != i0) & (v >= 0.05 * v0) & (v <= 0.95 * v0) & (a < 85.0) & (a - a0 >= 1.0)
    if not use.any():
        return None
    vk = v[use]
    c_all, s_all = cosd(a), sind(a)  # the trigonometry once for the reference and the pairs
    c1, c2 = float(c_all[i0]), c_all[use]
    t1, t2 = float(s_all[i0]) / c1, s_all[use] / c2
    with np.errstate(divide="ignore", invalid="ignore"):
        m2 = (t1 - t2) * (t1 + t2) / (4.0 * (np.log(c2 / c1) + np.log(vk) - math.log(v0)))
    m2 = m2[np.isfinite(m2) & (m2 > 0.0)]
    return float(np.median(np.sqrt(m2))) if m2.size else None
