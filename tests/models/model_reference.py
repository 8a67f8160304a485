"""Independent 30-digit evaluations of the models of models.md, written from the equations as
printed (Eq. 2-13), not from the production code: literal Fresnel (Eq. 10-11, both directions),
literal wave vectors, literal F. Used by the accuracy tests only."""

from __future__ import annotations

import mpmath as mp
from series_reference import series_mp

DPS = 30
ROUGH_LAMBDA = mp.mpf("0.55")


def rad(deg):
    return mp.radians(mp.mpf(deg))


def fresnel_f(alpha_i, r):
    """Eq. 10 with Eq. 11 (alpha_t = asin(sin alpha_i / r)); normal incidence by its limit."""
    if r == 1:
        return mp.mpf(0)
    if alpha_i == 0:
        return ((r - 1) / (r + 1)) ** 2
    at = mp.asin(mp.sin(alpha_i) / r)
    d, s = alpha_i - at, alpha_i + at
    return mp.mpf(1) / 2 * mp.sin(d) ** 2 / mp.sin(s) ** 2 * (1 + mp.cos(s) ** 2 / mp.cos(d) ** 2)


def wolff_factors(ti, tr, n):
    """[1 - f(ti, n)] {1 - f(asin(sin tr / n), 1/n)} (Eq. 9, dielectric -> air literally)."""
    n = mp.mpf(n)
    inner = mp.asin(mp.sin(tr) / n)
    return (1 - fresnel_f(ti, n)) * (1 - fresnel_f(inner, 1 / n))


def oren_nayar(ti, tr, phi, sa_deg):
    """Eq. 7 times pi (units rho E0 / pi), cos dphi = -cos phi_r."""
    s2 = rad(sa_deg) ** 2
    A = 1 - mp.mpf("0.5") * s2 / (s2 + mp.mpf("0.33"))
    B = mp.mpf("0.45") * s2 / (s2 + mp.mpf("0.09"))
    alpha, beta = max(ti, tr), min(ti, tr)
    cdphi = -mp.cos(phi)
    if beta == mp.pi / 2:  # ti = tr = 90 deg: cos ti tan beta -> 1 along ti = tr
        term = mp.sin(alpha)
    else:
        term = mp.cos(ti) * mp.sin(alpha) * mp.tan(beta)
    return mp.cos(ti) * A + B * max(0, cdphi) * term


def bk_quantities(ti, tr, phi, lam):
    k = 2 * mp.pi / lam
    vx = k * (mp.sin(ti) - mp.sin(tr) * mp.cos(phi))
    vy = -k * mp.sin(tr) * mp.sin(phi)
    vz = -k * (mp.cos(ti) + mp.cos(tr))
    F = (1 + mp.cos(ti) * mp.cos(tr) - mp.sin(ti) * mp.sin(tr) * mp.cos(phi)) / (
        mp.cos(ti) * (mp.cos(ti) + mp.cos(tr))
    )
    return k, vx * vx + vy * vy, vz * vz, F


def factor(kind, ti, tr, F, n):
    if kind == "bk":
        return F * F
    if kind == "vh":
        return mp.cos(ti)
    return wolff_factors(ti, tr, n) * mp.cos(ti) ** 2


def model(name, ti_deg, tr_deg, phi_deg, params):
    """Radiance of a registry model at 30 digits (angles in degrees; params as in the registry)."""
    with mp.workdps(DPS):
        ti, tr, phi = rad(ti_deg), rad(tr_deg), rad(phi_deg)
        if name == "lambert":
            return mp.cos(ti)
        if name == "oren-nayar":
            return oren_nayar(ti, tr, phi, params["sigma_alpha"])
        if name == "wolff":
            return mp.cos(ti) * wolff_factors(ti, tr, params["n"])
        if name == "wolff-nayar-oren":
            return oren_nayar(ti, tr, phi, params["sigma_alpha"]) * wolff_factors(ti, tr, params["n"])
        if name.endswith("+vh-rough"):  # diffuse + normalised V-H lobe (analysis/models/combined.py)
            d, m = mp.mpf(params.get("diffuse_fraction", 0.5)), {"slope": params["slope"]}
            lobe = model("vh-rough", ti_deg, tr_deg, phi_deg, m) / model("vh-rough", 0.0, 0.0, 180.0, m)
            if name.startswith("lambert"):
                return d * mp.cos(ti) + (1 - d) * lobe
            sa = params["sigma_alpha"]
            return d * oren_nayar(ti, tr, phi, sa) / oren_nayar(0, 0, mp.pi, sa) + (1 - d) * lobe
        kind, form = name.split("-", 1)
        n = params.get("n")
        if form == "rough":
            m = mp.mpf(params["slope"])
            k, vxy2, vz2, F = bk_quantities(ti, tr, phi, ROUGH_LAMBDA)
            T, sigma = mp.mpf(1), m
            G = factor(kind, ti, tr, F, n)
            return mp.pi * G * T**2 / (vz2 * sigma**2) * mp.exp(-vxy2 * T**2 / (4 * vz2 * sigma**2))
        sigma, T, lam = (mp.mpf(params[x]) for x in ("sigma", "T", "wavelength"))
        k, vxy2, vz2, F = bk_quantities(ti, tr, phi, lam)
        g = sigma**2 * vz2
        G = factor(kind, ti, tr, F, n)
        if form == "slight":
            return mp.pi * g * T**2 * G * mp.exp(-(g + T**2 * vxy2 / 4))
        q = mp.sqrt(vxy2) * T
        if form == "series":
            return mp.pi * T**2 * G * series_mp("gauss", g, q)
        if form == "series-exp":
            return 2 * mp.pi * T**2 * G * series_mp("exp", g, q)
        raise KeyError(name)
