"""Combined models for real, near-Lambertian samples: a diffuse term plus a Beckmann-Kirchhoff
lobe, the usual choice of users of measured data (e.g. Torrance-Sparrow-like diffuse + specular
decompositions; CUReT's own parameter files fit Oren-Nayar plus a lobe).

    f(geo) = d * D(geo) / D_0 + (1 - d) * L(geo; m) / L_0(m)

- D: Lambert (cos theta_i) or Oren-Nayar (Eq. 7, units rho E0 / pi), D_0 its value with light and
  camera on the normal (1 for Lambert, A(sigma_alpha) for Oren-Nayar);
- L: the very-rough B-K lobe with the Vernold-Harvey factor (Eq. 4 with V-H; co-located Eq. 6),
  L_0(m) = (lambda^2 / 4 pi) / (4 m^2) its value on the normal, so that
      L / L_0 = 4 cos theta_i / (cos theta_i + cos theta_r)^2 * exp(-tan^2 theta_h / (4 m^2)),
  tan theta_h = |v_xy| / |v_z| (the tilt of the bisector), dimensionless;
- d in [0, 1] (`diffuse_fraction`): the diffuse share of the radiance with light and camera on the
  normal; m (`slope`) the lobe's RMS slope; the overall scale is the fit's free scale.

Identifiability (see `identifiability_warnings`): the lobe's slope is unknown when d -> 1 (no
lobe), sigma_alpha when d -> 0 (no diffuse term); and a broad lobe (m >~ 1) has nearly the
diffuse term's shape, so d and m trade off (strong correlation). tests/tables show on synthetic
data where the parameters are recovered.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .geometry import Geometry

FRACTION_EDGE = 0.02  # an interval of d reaching within this of 0 or 1: one term may be absent
BROAD_SLOPE = 1.0  # lobe slopes above this are nearly diffuse in shape


def _lobe_parts(geo: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(4 cos ti / (cos ti + cos tr)^2, -tan^2 theta_h / 4) of the normalised lobe, with its limits
    where cos ti + cos tr = 0 (theta_i = theta_r = 90 deg): 0 away from the forward-grazing
    specular direction (the exponential wins), inf on it (the V-H Eq. 4 divergence, bk_closed_forms)."""
    s, rho = geo.csum, geo.rho
    pos = s > 0.0
    s_safe = np.where(pos, s, 1.0)
    shape = np.where(pos, 4.0 * geo.ci / (s_safe * s_safe), np.where(rho > 0.0, 0.0, np.inf))
    q = np.where(pos, -0.25 * (rho / s_safe) ** 2, 0.0)
    return shape, q


def _diffuse_parts(geo: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(cos ti, max(0, -cos phi_r) sin alpha cos ti tan beta): Eq. 7 = A cos ti + B term."""
    ti_is_beta = geo.ci >= geo.cr
    s_alpha = np.where(ti_is_beta, geo.sr, geo.si)
    c_beta = np.where(ti_is_beta, 1.0, np.where(geo.cr > 0, geo.cr, 1.0))
    term = np.maximum(0.0, -geo.cp) * s_alpha * np.where(ti_is_beta, geo.si, geo.ci * geo.sr / c_beta)
    return np.array(geo.ci, dtype=float), term


def _weighted_lobe(diffuse_fraction: Any, shape: np.ndarray, q: np.ndarray, slope: Any) -> np.ndarray:
    """(1 - d) L / L_0: inf on the documented divergence (theta_i = theta_r = 90 deg forward) while
    the lobe has weight, and exactly 0 at d = 1 (no lobe: the diffuse model's value, not 0 * inf)."""
    with np.errstate(invalid="ignore"):  # inf * exp(0) on the divergence only
        lobe = shape * np.exp(q / (slope * slope))
    w = 1.0 - np.asarray(diffuse_fraction, dtype=float)
    return np.where(w > 0.0, w * np.where(w > 0.0, lobe, 0.0), 0.0)


def lambert_lobe_form(geo: Geometry) -> Callable[..., np.ndarray]:
    """d cos theta_i + (1 - d) L / L_0 (module docstring) bound to `geo` (analysis.models.prepare)."""
    diffuse = np.array(geo.ci, dtype=float)
    shape, q = _lobe_parts(geo)

    def f(diffuse_fraction: Any, slope: Any) -> np.ndarray:
        return diffuse_fraction * diffuse + _weighted_lobe(diffuse_fraction, shape, q, slope)

    return f


def oren_nayar_lobe_form(geo: Geometry) -> Callable[..., np.ndarray]:
    """d ON(sigma_alpha) / A(sigma_alpha) + (1 - d) L / L_0 bound to `geo`."""
    ci, term = _diffuse_parts(geo)
    shape, q = _lobe_parts(geo)

    def f(sigma_alpha: Any, diffuse_fraction: Any, slope: Any) -> np.ndarray:
        s2 = (sigma_alpha * (np.pi / 180.0)) ** 2
        a, b = 1.0 - 0.5 * s2 / (s2 + 0.33), 0.45 * s2 / (s2 + 0.09)
        return diffuse_fraction * (ci + (b / a) * term) + _weighted_lobe(diffuse_fraction, shape, q, slope)

    return f


def lambert_lobe(geo: Geometry, diffuse_fraction: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """d cos theta_i + (1 - d) L / L_0 (module docstring); the same arithmetic as its form."""
    return lambert_lobe_form(geo)(np.asarray(diffuse_fraction, dtype=float), np.asarray(slope, dtype=float))


def oren_nayar_lobe(
    geo: Geometry, sigma_alpha: np.ndarray, diffuse_fraction: np.ndarray, slope: np.ndarray
) -> np.ndarray:
    """d ON(sigma_alpha) / A(sigma_alpha) + (1 - d) L / L_0 (module docstring)."""
    return oren_nayar_lobe_form(geo)(
        np.asarray(sigma_alpha, dtype=float),
        np.asarray(diffuse_fraction, dtype=float),
        np.asarray(slope, dtype=float),
    )


def identifiability_warnings(params: Mapping[str, Any]) -> list[str]:
    """Warnings for a combined fit from its parameters ({name: FitParam-like with value, ci95})."""
    out: list[str] = []
    d = params.get("diffuse_fraction")
    m = params.get("slope")
    if d is None:
        return out
    ci = getattr(d, "ci95", None)
    lo, hi = ci if ci is not None else (0.0, 1.0)
    if hi >= 1.0 - FRACTION_EDGE:
        out.append(
            f"diffuse_fraction {d.value:.3g} (95 % CI up to {hi:.3g}): the data do not need the lobe; "
            "its slope is not identified"
        )
    if lo <= FRACTION_EDGE:
        out.append(
            f"diffuse_fraction {d.value:.3g} (95 % CI down to {lo:.3g}): the data do not need the diffuse "
            "term; its parameters are not identified"
        )
    if m is not None and m.value > BROAD_SLOPE:
        out.append(
            f"lobe slope {m.value:.3g} > {BROAD_SLOPE:g}: a lobe this broad is nearly diffuse in shape, "
            "so the diffuse fraction and the slope trade off"
        )
    return out
