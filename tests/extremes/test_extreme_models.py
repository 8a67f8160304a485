"""Extreme corners of every registry model, swept systematically in one place (issue 6).

Corners: theta = 0, 89.99 and 90 deg (co-located rig); g = (4 pi sigma cos theta / lambda)^2 of
1e-8 and 1e8 at normal incidence; slope 0.01 and 10; n = 1.0001; sigma_alpha = 0. For every
model of the registry the whole corner grid is evaluated in ONE vectorised call and checked:

* no NaN, no numpy warning, no negative radiance; +inf only where models.md / bk_closed_forms
  document a divergence (the Beckmann F^2 forms at cos theta = 0 with a rough surface);
* every element equals the scalar evaluation of the same corner (vectorisation changes nothing);
* the value agrees with an independent reference written here from the co-located equations of
  models.md (Eqs. 3, 5, 6, 8, 12 and the co-located forms of 1 and 13): the classic amplitude
  Fresnel coefficients instead of the production cancellation-free form, a brute-force
  log-sum-exp of the series terms instead of the production peak-window/quadrature engine, and
  at g = 1e8 the asymptotic expansions S ~ (1/g)(1 + 1/g + 2/g^2) (Gaussian correlation, from
  e^-g Ei(g)) and S ~ 1/g^2 + 3/g^3 + 11/g^4 (exponential correlation) where the brute force
  would need 1e6 terms.

The references are evaluated in logarithms, so an exponent far below -745 compares as 0 against
0 (both underflow) instead of hiding a wrong number behind 0/0.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.special import gammaln, logsumexp

from analysis.models import REGISTRY, evaluate

THETAS = (0.0, 89.99, 90.0)
LAMBDA = 0.55  # um, the series' wavelength in this sweep (= the rough forms' fixed constant)
K = 2.0 * math.pi / LAMBDA
G0 = (1e-8, 1e8)  # g at theta = 0 (co-located: g = (2 k sigma cos theta)^2)
T_UM = (1.0, 30.0)
SLOPES = (0.01, 10.0)
NS = (1.0001, 1.5)
SIGMA_ALPHAS = (0.0, 30.0)
DIFFUSE_FRACTIONS = (0.0, 0.5, 1.0)  # diffuse + lobe models (analysis/models/combined.py)
RTOL = 1e-9  # the models' documented bounds are ~1e-12; the float references here are ~1e-11


def _sigma_for(g0: float) -> float:
    """sigma (um) whose g at normal incidence is g0."""
    return math.sqrt(g0) / (2.0 * K)


def _corners(name: str) -> list[dict[str, float]]:
    """The corner grid of one model: theta x its parameters' corners."""
    names = REGISTRY[name].param_names
    axes: dict[str, tuple[float, ...]] = {"theta": THETAS}
    if "slope" in names:
        axes["slope"] = SLOPES
    if "sigma" in names:
        axes["sigma"] = tuple(_sigma_for(g) for g in G0)
        axes["T"] = T_UM
        axes["wavelength"] = (LAMBDA,)
    if "n" in names:
        axes["n"] = NS
    if "sigma_alpha" in names:
        axes["sigma_alpha"] = SIGMA_ALPHAS
    if "diffuse_fraction" in names:
        axes["diffuse_fraction"] = DIFFUSE_FRACTIONS
    keys = list(axes)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*axes.values())]


# --- independent references (co-located, theta < 90 deg unless stated) -----------------------------


def _fresnel_f(theta_deg: float, n: float) -> float:
    """Unpolarised Fresnel reflectance from the amplitude coefficients (air -> dielectric)."""
    if theta_deg == 90.0:
        return 1.0
    c, s = math.cos(math.radians(theta_deg)), math.sin(math.radians(theta_deg))
    ct = math.sqrt(1.0 - (s / n) ** 2)
    rs = (c - n * ct) / (c + n * ct)
    rp = (n * c - ct) / (n * c + ct)
    return 0.5 * (rs * rs + rp * rp)


def _ln_series(kind: str, g: float, q: float) -> float:
    """ln S(g, q) = ln e^-g sum_{m>=1} g^m/m! h(m): brute force, or the g -> inf asymptotics."""
    if g > 1e6:
        assert q == 0.0, "asymptotic reference only at vxy = 0"
        if kind == "gauss":
            return -math.log(g) + math.log1p(1.0 / g + 2.0 / g**2)
        return -2.0 * math.log(g) + math.log1p(3.0 / g + 11.0 / g**2)
    width = 40.0 * math.sqrt(g) + 60.0
    m = np.arange(max(1.0, math.floor(g - width)), math.ceil(g + width) + 1.0)
    ln_t = m * math.log(g) - gammaln(m + 1.0) - g
    if kind == "gauss":
        ln_t += -np.log(m) - q * q / (4.0 * m)
    else:
        ln_t += np.log(m) - 1.5 * np.log(m * m + q * q)
    return float(logsumexp(ln_t))


def _ln_factor(factor: str, c: float, theta: float, n: float | None) -> float:
    """ln of the geometrical factor replacing F^2: bk 1/cos^4, vh cos, fresnel (1 - f)^2 cos^2."""
    if factor == "bk":
        return -4.0 * math.log(c)
    if factor == "vh":
        return math.log(c)
    assert n is not None
    return 2.0 * math.log1p(-_fresnel_f(theta, n)) + 2.0 * math.log(c)


def _reference(name: str, p: dict[str, float]) -> float:
    """The co-located radiance of `name` at the corner `p` (A = rho = E0 = 1, no spike)."""
    th = p["theta"]
    n = p.get("n")
    c, s = math.cos(math.radians(th)), math.sin(math.radians(th))
    if th == 90.0:
        c = 0.0
    if name == "lambert":
        return c
    if name in ("oren-nayar", "wolff-nayar-oren"):
        s2 = math.radians(p["sigma_alpha"]) ** 2
        a, b = 1.0 - 0.5 * s2 / (s2 + 0.33), 0.45 * s2 / (s2 + 0.09)
        on = a * c + b * s * s  # Eq. 8 (limb brightening B at 90 deg)
        return on if name == "oren-nayar" else on * (1.0 - _fresnel_f(th, n)) ** 2
    if name == "wolff":
        return c * (1.0 - _fresnel_f(th, n)) ** 2  # Eq. 12
    if name.endswith("+vh-rough"):  # d D / D(0) + (1 - d) L / L(0): both terms normalised at theta = 0
        diffuse = name.removesuffix("+vh-rough")
        normal = {**p, "theta": 0.0}
        d = p["diffuse_fraction"]
        return (d * _reference(diffuse, p) / _reference(diffuse, normal)
                + (1.0 - d) * _reference("vh-rough", p) / _reference("vh-rough", normal))
    factor, form = name.split("-", 1)
    if form == "rough":
        if th == 90.0:
            return 0.0  # exp(-tan^2 / 4 m^2) beats every power of 1/cos
        m = p["slope"]
        ln_i = (2.0 * math.log(LAMBDA) - math.log(16.0 * math.pi) - 2.0 * math.log(m)
                - (s / c) ** 2 / (4.0 * m * m))
        ln_i += {"bk": -6.0 * math.log(c), "vh": -math.log(c)}.get(factor, 0.0)  # Eqs. 5, 6
        if factor == "fresnel":
            ln_i += 2.0 * math.log1p(-_fresnel_f(th, n))  # co-located Eq. 13
        return math.exp(ln_i)
    sigma, T = p["sigma"], p["T"]
    if th == 90.0:
        return math.inf if factor == "bk" else 0.0  # F^2 ~ 1/cos^4 beats g ~ cos^2; vh, mu vanish
    g = (2.0 * K * sigma * c) ** 2
    q = 2.0 * K * s * T
    ln_f2 = _ln_factor(factor, c, th, n)
    if form == "slight":  # Eq. 3
        ln_i = math.log(math.pi * T * T) + math.log(g) + ln_f2 - (g + 0.25 * q * q)
    else:  # Eq. 1 diffuse part / exponential-correlation series
        kind = "gauss" if form == "series" else "exp"
        pref = math.pi if kind == "gauss" else 2.0 * math.pi
        ln_i = math.log(pref * T * T) + ln_f2 + _ln_series(kind, g, q)
    return math.exp(ln_i) if ln_i > -745.0 else 0.0


def _documented_inf(name: str, p: dict[str, float]) -> bool:
    """bk_closed_forms: the Beckmann F^2 series and Eq. 3 diverge at cos theta_i = 0 (sigma > 0)."""
    return name.startswith("bk-") and not name.endswith("-rough") and p["theta"] == 90.0


# --- the sweep ----------------------------------------------------------------------------------


def _evaluate_grid(name: str) -> tuple[list[dict[str, float]], np.ndarray]:
    corners = _corners(name)
    theta = np.array([c["theta"] for c in corners])
    params = {k: np.array([c[k] for c in corners]) for k in REGISTRY[name].param_names}
    values = evaluate(name, theta, **params)
    assert values.shape == theta.shape and values.dtype == np.float64
    return corners, values


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_corner_is_finite_or_the_documented_inf(name: str) -> None:
    corners, values = _evaluate_grid(name)
    assert not np.any(np.isnan(values)), name
    assert np.all(values >= 0.0), name
    for c, v in zip(corners, values, strict=True):
        if np.isinf(v):
            assert _documented_inf(name, c), (name, c, v)
        if _documented_inf(name, c):
            assert v == np.inf, (name, c, v)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_vectorised_corner_grid_equals_scalar_calls(name: str) -> None:
    corners, values = _evaluate_grid(name)
    for c, v in zip(corners, values, strict=True):
        kw = {k: x for k, x in c.items() if k != "theta"}
        one = evaluate(name, c["theta"], **kw)
        assert one.shape == ()
        assert float(one) == v or (math.isinf(v) and float(one) == v), (name, c, float(one), v)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_corner_matches_an_independent_limit(name: str) -> None:
    corners, values = _evaluate_grid(name)
    checked = 0
    for c, v in zip(corners, values, strict=True):
        ref = _reference(name, c)
        if math.isinf(ref):
            assert v == ref, (name, c, v)
            continue
        assert v == pytest.approx(ref, rel=RTOL, abs=1e-300), (name, c, v, ref)
        checked += 1
    assert checked >= len(corners) // 2


def test_the_corners_reach_the_regimes_they_claim() -> None:
    """The sweep really visits g = 1e-8 and 1e8 (not just a nearby value) and gives both series
    their two limits: Eq. 3 at g -> 0 and the very-rough Eq. 4 at g -> inf."""
    for g0 in G0:
        sigma = _sigma_for(g0)
        assert (2.0 * K * sigma) ** 2 == pytest.approx(g0, rel=1e-12)
        for factor in ("bk", "vh", "fresnel"):
            kw: dict[str, float] = {"n": 1.0001} if factor == "fresnel" else {}
            series = float(evaluate(f"{factor}-series", 0.0, sigma=sigma, T=1.0, wavelength=LAMBDA, **kw))
            if g0 < 1.0:
                slight = float(evaluate(f"{factor}-slight", 0.0, sigma=sigma, T=1.0, wavelength=LAMBDA, **kw))
                assert series == pytest.approx(slight, rel=2 * g0)  # next term: g^2/8 against g
            else:
                rough = float(evaluate(f"{factor}-rough", 0.0, slope=sigma / 1.0, **kw))
                assert series == pytest.approx(rough, rel=2 / g0)  # S/g = 1/g^2 (1 + 1/g + ...)


def test_n_barely_above_one_is_a_limit_not_a_cancellation() -> None:
    """n = 1.0001: the Fresnel loss at normal incidence is ((n-1)/(n+1))^2 ~ 2.5e-9, computed to
    full relative precision (1 - T, not 1 - (1 - f)), and it grows to total reflection at 90 deg."""
    n = 1.0001
    th = np.array(THETAS)
    w = evaluate("wolff", th, n=n)
    lam = evaluate("lambert", th)
    f0 = ((n - 1) / (n + 1)) ** 2
    assert 1.0 - w[0] / lam[0] == pytest.approx(1.0 - (1.0 - f0) ** 2, rel=1e-6)
    assert w[2] == 0.0
    # at 89.99 deg the refraction angle is far from grazing inside the medium: a real loss
    assert 0.0 < w[1] < lam[1]
    assert w[1] / lam[1] == pytest.approx((1 - _fresnel_f(89.99, n)) ** 2, rel=1e-9)


def test_sigma_alpha_zero_is_exactly_lambert_and_wolff() -> None:
    th = np.array(THETAS)
    assert np.array_equal(evaluate("oren-nayar", th, sigma_alpha=0.0), evaluate("lambert", th))
    for n in NS:
        assert np.array_equal(evaluate("wolff-nayar-oren", th, sigma_alpha=0.0, n=n),
                              evaluate("wolff", th, n=n))


CLOSED_FORMS = sorted(n for n in REGISTRY if "series" not in n and "slight" not in n)


@pytest.mark.parametrize("name", CLOSED_FORMS)
def test_closed_forms_follow_their_reference_over_the_whole_angle_range(name: str) -> None:
    """Between the corners too: 0..90 deg in 0.5 deg steps plus 89.99 deg, at every parameter
    corner, one vectorised call per corner; slope 0.01 underflows beyond ~2 deg, slope 10 stays
    a broad lobe, both against the reference to RTOL."""
    th = np.sort(np.concatenate([np.arange(0.0, 90.01, 0.5), [89.99]]))
    params = {k: v for k, v in _corners(name)[0].items() if k != "theta"}
    combos = {c_key: sorted({c[c_key] for c in _corners(name)}) for c_key in params}
    seen_positive = 0
    for combo in itertools.product(*combos.values()):
        kw = dict(zip(combos, combo, strict=True))
        v = evaluate(name, th, **kw)
        assert np.all(np.isfinite(v)) and np.all(v >= 0.0)
        ref = np.array([_reference(name, {"theta": t, **kw}) for t in th])
        np.testing.assert_allclose(v, ref, rtol=RTOL, atol=1e-300, err_msg=f"{name} {kw}")
        seen_positive += int(np.count_nonzero(v > 0))
    assert seen_positive > th.size // 2
