"""Hypothesis sweeps of the whole valid domain: no NaN, no numpy warning (pytest turns
RuntimeWarning into errors), non-negative radiance, inf only where the Beckmann F^2 diverges."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from analysis.models import REGISTRY, evaluate, exponential_series, gaussian_series
from analysis.models.geometry import cosd

angle = st.one_of(st.floats(0.0, 90.0), st.sampled_from([0.0, 1e-12, 45.0, 89.9999999, 90.0]))
azimuth = st.one_of(st.floats(-360.0, 360.0), st.sampled_from([0.0, 90.0, 180.0, 360.0]))


def _param(p) -> st.SearchStrategy[float]:
    edge = st.sampled_from([p.lower, p.upper, p.default])
    if p.lower > 0 and p.upper / p.lower > 1e3:
        lo, hi = p.lower, p.upper
        logs = st.floats(np.log10(lo), np.log10(hi)).map(lambda x: float(np.clip(10**x, lo, hi)))
        return st.one_of(edge, logs)
    return st.one_of(edge, st.floats(p.lower, p.upper))


@st.composite
def model_inputs(draw):
    name = draw(st.sampled_from(sorted(REGISTRY)))
    spec = REGISTRY[name]
    params = {p.name: draw(_param(p)) for p in spec.params}
    ti = draw(angle)
    if draw(st.booleans()):
        return name, ti, None, 180.0, params
    return name, ti, draw(angle), draw(azimuth), params


@settings(max_examples=300, deadline=None)
@given(model_inputs())
def test_every_model_is_finite_or_a_documented_inf(inp) -> None:
    name, ti, tr, phi, params = inp
    v = float(evaluate(name, ti, tr, phi, **params))
    assert not np.isnan(v)
    assert v >= 0.0
    if np.isinf(v):
        # only the Beckmann F^2 forms at cos(theta_i) = 0, and the V-H Eq. 4 at the forward-grazing
        # specular point (1/(4 m^2 cos ti) along the specular direction), see bk_closed_forms
        bk = name.startswith("bk-") and ti == 90.0
        forward = float(cosd(phi)) == 1.0  # phi_r = 0 to double precision (e.g. -1e-100 deg)
        # the diffuse + V-H lobe models inherit the lobe's divergence there (unless d = 1)
        lobe = name == "vh-rough" or (name.endswith("+vh-rough") and params["diffuse_fraction"] < 1.0)
        grazing = lobe and ti == 90.0 and tr == 90.0 and forward
        assert bk or grazing, (name, ti, tr, phi, params)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(REGISTRY)), st.lists(st.floats(0.0, 90.0), min_size=1, max_size=20))
@example("bk-series", [44.27853160223011])
def test_vectorised_equals_scalar(name, angles) -> None:
    """Array and scalar calls agree within the model's documented error bound (2e-15 for the
    closed forms, 1e-12 for the series). Bit-for-bit equality is more than numpy promises: its SIMD
    and scalar exp/log loops may round an ulp apart, and a B-K exponent of size E multiplies that
    by E (Hypothesis found bk-series at 44.28 deg 21 ulp apart)."""
    spec = REGISTRY[name]
    th = np.array(angles)
    vec = evaluate(name, th, **spec.defaults())
    one = np.array([float(evaluate(name, t, **spec.defaults())) for t in th])
    assert not np.any(np.isnan(vec)) and np.array_equal(np.isinf(vec), np.isinf(one))
    fin = np.isfinite(one)
    np.testing.assert_allclose(vec[fin], one[fin], rtol=spec.error_bound, atol=0.0)


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.just(0.0), st.floats(1e-300, 1e14)), st.one_of(st.just(0.0), st.floats(1e-6, 1e8)),
       st.sampled_from([1e-6, 1e-10, 1e-15]))
def test_series_engine_never_nan(g, q, tol) -> None:
    for fn in (gaussian_series, exponential_series):
        r = fn(g, q, tol)
        assert not np.isnan(r.value) and not np.isnan(r.log_value)
        assert r.value >= 0 and r.log_value < np.inf
        assert r.bound <= 10 * tol
