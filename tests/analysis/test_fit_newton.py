"""One free parameter: the multistart's bracketed Newton (analysis.fitting.problem.newton_1d) reaches
the global minimum of the projected chi^2, converges to the fit tolerance and stops at a bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from analysis.fitting import fit_model
from analysis.fitting.parameters import Parameter, ParameterSet
from analysis.fitting.problem import Problem, newton_1d
from analysis.models import ModelSpec, ParamSpec, evaluate, prepare, register, unregister

ANGLES = np.arange(0.0, 86.0, 5.0)
X = np.radians(ANGLES)
FREQ = ParamSpec("freq", "", 0.5, 12.0, 1.0, "frequency of the toy ripple", (2.0, 4.0, 6.0, 8.0, 10.0))


def _ripple(geo, freq):
    """2 + sin(freq theta_i) (theta_i in radians): chi^2(freq) has a basin every ~4 in freq."""
    theta = np.arctan2(geo.si, geo.ci)
    return 2.0 + np.sin(freq * theta)


@pytest.fixture()
def ripple():
    spec = register(ModelSpec("toy-ripple", "2 + sin(f theta) (test)", "none", (FREQ,), _ripple))
    yield spec
    unregister("toy-ripple")


def _profiled_chi2(f: np.ndarray, y: np.ndarray, se: np.ndarray) -> np.ndarray:
    """chi^2 with the best scale per column of f (n, m), written out independently of the fitter."""
    w2 = 1.0 / se**2
    s = (w2 @ (f * y[:, None])) / (w2 @ (f * f))
    return np.sum(w2[:, None] * (y[:, None] - s * f) ** 2, axis=0)


@pytest.mark.parametrize("truth,seed", [(3.0, 0), (7.5, 1), (10.5, 2), (5.2, 3)])
def test_one_parameter_fit_reaches_the_global_minimum_of_a_multimodal_chi2(ripple, truth, seed):
    f = 2.0 + np.sin(truth * X)
    se = 0.01 * f
    y = f + np.random.default_rng(seed).normal(0.0, se)
    fit = fit_model("toy-ripple", y, se, ANGLES)
    scan = np.geomspace(0.5, 12.0, 20001)
    chi2 = _profiled_chi2(2.0 + np.sin(np.outer(X, scan)), y, se)
    assert fit.converged
    assert fit.chi2 <= chi2.min() * (1.0 + 1e-9) + 1e-12, (fit.chi2, chi2.min(), scan[np.argmin(chi2)])
    assert abs(fit.params["freq"].value - scan[np.argmin(chi2)]) < 2e-3 * truth


@pytest.mark.parametrize("rel,seed", [(0.001, 4), (0.01, 5), (0.1, 6)])
def test_vh_rough_optimum_matches_a_tight_scalar_minimisation(rel, seed):
    f = evaluate("vh-rough", ANGLES, slope=0.6)
    f = f / f[0]
    se = rel * (0.15 + f)
    y = f + np.random.default_rng(seed).normal(0.0, se)
    fit = fit_model("vh-rough", y, se, ANGLES)
    model = prepare("vh-rough", ANGLES[:, None])

    def chi2(lnm: float) -> float:
        return float(_profiled_chi2(model(slope=np.array([math.exp(lnm)])), y, se)[0])

    ref = minimize_scalar(chi2, bounds=(math.log(0.3), math.log(1.2)), method="bounded",
                          options={"xatol": 1e-12})
    slope = fit.params["slope"]
    assert abs(math.log(slope.value) - ref.x) < 1e-4 * slope.stderr / slope.value
    assert fit.chi2 <= ref.fun * (1.0 + 1e-10) + 1e-12
    # the standard error from the Gauss-Newton covariance (J^T J)^-1 of the weighted residuals
    # w (y - s f(ln m)) in (s, ln m) at the reference optimum, Birge-scaled, written out here
    fm = model(slope=np.array([math.exp(ref.x)]))[:, 0]
    w = 1.0 / se
    s = float(np.sum(w * w * fm * y) / np.sum(w * w * fm * fm))
    h = 1e-6
    dfm = (model(slope=np.array([math.exp(ref.x + h)]))[:, 0]
           - model(slope=np.array([math.exp(ref.x - h)]))[:, 0]) / (2.0 * h)
    jac = np.column_stack([-w * fm, -w * s * dfm])
    birge = max(1.0, fit.chi2 / (ANGLES.size - 2))
    se_ln = math.sqrt(np.linalg.inv(jac.T @ jac)[1, 1] * birge)
    assert slope.stderr / slope.value == pytest.approx(se_ln, rel=1e-5)


def test_minimum_beyond_a_bound_stops_there_converged():
    """Data flatter than cos^0.1 (the toy's lower bound): the optimum is the bound itself."""
    spec = register(ModelSpec("toy-lobe-bound", "cos^p (test)", "none",
                              (ParamSpec("power", "", 0.1, 50.0, 1.0, "exponent", (0.5, 2.0, 5.0)),),
                              lambda geo, power: geo.ci**power))
    try:
        y = np.cos(X) ** 0.02
        fit = fit_model("toy-lobe-bound", y, np.full(y.size, 1e-3), ANGLES)
    finally:
        unregister(spec.name)
    assert fit.converged
    assert fit.params["power"].value == pytest.approx(0.1, rel=1e-9)
    assert any("sits at its bound" in w for w in fit.warnings)


def test_newton_stays_inside_the_bracket_of_its_basin():
    """Started in a side basin with that basin's bracket, the Newton iteration ends at the side
    basin's minimum (not the global one): the bracket is what keeps multistart starts distinct."""
    prepared = prepare("vh-rough", ANGLES[:, None])
    f = prepared(slope=0.6)[:, 0]
    y, se = f / f[0], np.full(ANGLES.size, 1e-3)
    ps = ParameterSet([Parameter("slope", 0.3, 1e-6, 1e6, True, True, "")], {})
    prob = Problem(prepared, y, se, ps)
    lo, hi = math.log(0.05), math.log(0.2)  # the true slope 0.6 lies outside
    sol = newton_1d(prob, np.array([[math.log(0.1)]]), 1e-10, 100, np.array([[lo, hi]]))
    assert lo <= sol.u[0] <= hi
    assert sol.converged
    # chi^2 falls towards 0.6: the bracket's minimum is its upper end
    assert sol.u[0] == pytest.approx(hi, abs=1e-8)
