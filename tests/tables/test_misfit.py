"""The misfit error model (analysis.fitting.misfit): maximum-likelihood variance parameters,
calibrated intervals when the errors are estimated, and a fair fit for a wrong model.

Tolerances were fixed before the runs they judge: interval coverage by two-sided exact binomial
bounds; the "fair fit" criterion is that the fitted curve at the peak lies within a factor
0.4 .. 2.5 of the measured peak (a flat line near zero gives < 0.25)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import stats

from analysis.fitting.misfit import estimate_error_model, fit_with_misfit, rank
from analysis.models import evaluate

GRID = np.array(
    [
        (ti, tr, pr)
        for ti in (0, 15, 30, 45, 60, 75)
        for tr in (0, 15, 30, 45, 60, 75)
        for pr in (0.0, 90.0, 180.0)
    ],
    dtype=float,
)
COLOCATED = np.arange(0.0, 86.0, 5.0)


def test_estimate_error_model_recovers_rel_and_abs():
    rng = np.random.default_rng(7)
    f = rng.uniform(0.02, 1.0, 6000)
    r = rng.normal(0.0, np.sqrt((0.1 * f) ** 2 + 0.02**2))
    rel, ab = estimate_error_model(r, f, None)
    assert rel == pytest.approx(0.1, rel=0.1)
    assert ab == pytest.approx(0.02, rel=0.1)
    rel2, ab2 = estimate_error_model(1e3 * r, 1e3 * f, None)  # units do not matter
    assert rel2 == pytest.approx(rel, rel=1e-6) and ab2 == pytest.approx(1e3 * ab, rel=1e-6)


def test_error_model_adds_little_when_stderr_describes_the_scatter():
    rng = np.random.default_rng(8)
    f = rng.uniform(0.02, 1.0, 2000)
    se = 0.03 * np.ones_like(f)
    rel, ab = estimate_error_model(rng.normal(0.0, se), f, se)
    sd = np.sqrt(se**2 + (rel * f) ** 2 + ab**2)
    assert np.median(sd / se) < 1.05


def _half(ci: tuple[float, float], level: float) -> tuple[float, float]:
    """A central interval at `level` from a 95 % one formed in log space (the slope's)."""
    lo, hi = math.log(ci[0]), math.log(ci[1])
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo) * stats.norm.ppf(0.5 + level / 2) / stats.norm.ppf(0.975)
    return math.exp(c - h), math.exp(c + h)


def test_intervals_with_estimated_errors_are_calibrated():
    """No stderr given; the scatter is sd = 0.05 f + 0.005. The slope's 95 % interval must cover
    the truth as often as binomial(40, 0.95) allows, and its 50 % interval both ways."""
    ti, tr, pr = GRID.T
    truth = 0.45
    f = evaluate("vh-rough", ti, tr, pr, slope=truth)
    f = f / f.max()
    n_seeds, in95, in50 = 40, 0, 0
    for seed in range(n_seeds):
        rng = np.random.default_rng(100 + seed)
        y = 3.0 * f + rng.normal(0.0, 3.0 * (0.05 * f + 0.005))
        keep = y > 0
        res = fit_with_misfit("vh-rough", y[keep], None, ti[keep], tr[keep], pr[keep])
        p = res.fit.params["slope"]
        assert p.ci95 is not None
        in95 += p.ci95[0] <= truth <= p.ci95[1]
        lo, hi = _half(p.ci95, 0.5)
        in50 += lo <= truth <= hi
    assert stats.binom.ppf(0.025, n_seeds, 0.95) <= in95
    assert stats.binom.ppf(0.025, n_seeds, 0.5) <= in50 <= stats.binom.isf(0.025, n_seeds, 0.5)


@pytest.mark.parametrize(
    ("truth", "params"), [("vh-rough", {"slope": 0.5}), ("fresnel-rough", {"slope": 0.7, "n": 1.5})]
)
@pytest.mark.parametrize("model", ["lambert", "oren-nayar"])
def test_wrong_model_gets_a_fair_fit(truth, params, model):
    """B-K data with session-like standard errors, tiny at grazing angles: with the given errors
    alone the diffuse models sit near zero; with the misfit model they follow the data."""
    f = evaluate(truth, COLOCATED, **params)
    f = f / f[0]
    se = 0.003 * f + 1e-4
    y = f + np.random.default_rng(11).normal(0.0, se)
    given = fit_with_misfit(model, y, se, COLOCATED, estimate=False)
    fair = fit_with_misfit(model, y, se, COLOCATED)
    assert given.fit.predicted[0] / y[0] < 0.25  # the pathology the misfit model removes
    assert 0.4 <= fair.fit.predicted[0] / y[0] <= 2.5
    assert fair.error_model.estimated and fair.error_model.stderr_given
    d = fair.to_dict()
    assert d["error_model"]["intervals_include_misfit"] is True
    assert d["aic"] == pytest.approx(fair.aic) and d["aic_chi2"] == pytest.approx(fair.fit.aic)
    assert len(d["sd"]) == y.size and all(s > 0 for s in d["sd"])


def test_likelihood_aic_prefers_the_true_model():
    ti, tr, pr = GRID.T
    f = evaluate("vh-rough", ti, tr, pr, slope=0.4)
    rng = np.random.default_rng(5)
    y = f + rng.normal(0.0, 0.05 * f + 0.01 * f.max())
    keep = y > 0
    fits = {
        m: fit_with_misfit(m, y[keep], None, ti[keep], tr[keep], pr[keep]) for m in ("lambert", "vh-rough")
    }
    order = rank(fits)
    assert order[0][0] == "vh-rough" and order[1][2] > 10.0


def test_variance_ml_matches_a_multistart_reference():
    """The projected-Newton ML of (rel^2, abs^2) reaches the minimum that scipy's L-BFGS-B finds
    from five starts (the reference), to 1e-9 in the NLL, on random problems with and without se,
    with outliers, over six decades of scale."""
    from scipy import optimize

    from analysis.fitting import misfit

    rng = np.random.default_rng(11)
    for _ in range(40):
        n = int(rng.integers(5, 200))
        f = rng.lognormal(0.0, 1.5, n) * 10 ** rng.uniform(-3, 3)
        rel, ab = rng.choice([0.0, rng.uniform(0, 0.5)]), rng.choice([0.0, rng.uniform(0, 1) * np.median(f)])
        se = None if rng.random() < 0.5 else np.abs(rng.normal(0, 0.05, n)) * f + 1e-6 * f.max()
        sd = np.sqrt((0 if se is None else se**2) + (rel * f) ** 2 + ab**2) + 1e-12
        r = rng.normal(0, 1, n) * sd
        r[:2] *= 30.0 if rng.random() < 0.3 else 1.0
        got = estimate_error_model(r, f, se)
        scale = float(max(np.max(np.abs(f)), np.max(np.abs(r))))
        r2, f2 = (r / scale) ** 2, (f / scale) ** 2
        c = (np.zeros(n) if se is None else (se / scale) ** 2) + misfit.FLOOR**2
        ref = min(
            optimize.minimize(functools.partial(misfit._nll, r2, f2, c), x0, method="L-BFGS-B",
                              bounds=[(0, None)] * 2, options={"ftol": 1e-15, "gtol": 1e-14}).fun
            for x0 in ([0.01, 0.01], [0.1, 0.0], [0.0, 0.1], [1.0, 1e-4], [1e-4, 1.0])
        )
        mine = misfit._nll(r2, f2, c, np.array([got[0] ** 2, (got[1] / scale) ** 2]))
        assert mine <= ref + 1e-9 * (1 + abs(ref)), (mine, ref)


def test_error_model_converges_on_the_curet_samples_that_did_not(curet_dir):
    """CUReT fits that the earlier scheme (grid restarts, damped rel/abs, 8 refits) left
    unconverged: sample 41 (all four lobe models), 9 and 33 (corrected-bk, lambert+vh-rough). The
    warm-started, variance-damped reweighting converges on each within MAX_ITER."""
    from analysis.fitting.misfit import MAX_ITER
    from analysis.tables import read_curet

    cases = {41: ("vh-rough", "corrected-bk", "lambert+vh-rough", "oren-nayar+vh-rough"),
             9: ("corrected-bk", "lambert+vh-rough"), 33: ("corrected-bk", "lambert+vh-rough")}
    for t in read_curet(curet_dir / "abrdf.dat", "9,33,41"):
        for model in cases[t.source["sample"]]:
            res = fit_with_misfit(model, t.value, None, t.theta_i, t.theta_r, t.phi_r)
            em = res.error_model
            assert res.ok and em.converged and em.iterations <= MAX_ITER, (t.source["sample"], model, em)
