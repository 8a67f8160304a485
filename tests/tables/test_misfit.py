"""The misfit error model (analysis.fitting.misfit): maximum-likelihood variance parameters,
calibrated intervals when the errors are estimated, and a fair fit for a wrong model.

Tolerances were fixed before the runs they judge: interval coverage by two-sided exact binomial
bounds; the "fair fit" criterion is that the fitted curve at the peak lies within a factor
0.4 .. 2.5 of the measured peak (a flat line near zero gives < 0.25)."""

from __future__ import annotations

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
