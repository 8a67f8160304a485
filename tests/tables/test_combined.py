"""Diffuse + B-K lobe models (analysis/models/combined.py): identifiable on synthetic data at a
bidirectional grid, with warnings where they are not.

Tolerances fixed before the runs: 95 % interval coverage judged by the two-sided exact binomial
bound; the 50 % interval of the slope (from its 95 % one, in log space) both ways."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from analysis.fitting.misfit import fit_with_misfit
from analysis.models import evaluate, prepare

GRID = np.array(
    [
        (ti, tr, pr)
        for ti in (0, 15, 30, 45, 60, 75)
        for tr in (0, 15, 30, 45, 60, 75)
        for pr in (0.0, 90.0, 180.0)
    ],
    dtype=float,
)


def _noisy(model: str, truth: dict, seed: int) -> tuple[np.ndarray, ...]:
    ti, tr, pr = GRID.T
    f = evaluate(model, ti, tr, pr, **truth)
    y = 2.0 * f + np.random.default_rng(seed).normal(0.0, 2.0 * (0.03 * f + 0.003 * f.max()))
    k = y > 0
    return y[k], ti[k], tr[k], pr[k]


def test_normalisation_and_prepared_form_agree():
    ti, tr, pr = GRID.T
    for model, p in (
        ("lambert+vh-rough", {"diffuse_fraction": 0.3, "slope": 0.4}),
        ("oren-nayar+vh-rough", {"sigma_alpha": 25.0, "diffuse_fraction": 0.3, "slope": 0.4}),
    ):
        assert float(evaluate(model, 0.0, 0.0, 180.0, **p)) == pytest.approx(
            1.0, rel=1e-14
        )  # both terms 1 there
        a, b = evaluate(model, ti, tr, pr, **p), prepare(model, ti, tr, pr)(**p)
        np.testing.assert_allclose(b, a, rtol=1e-13)
    # d = 1 is the diffuse model, d = 0 the normalised lobe
    np.testing.assert_allclose(
        evaluate("lambert+vh-rough", ti, tr, pr, diffuse_fraction=1.0, slope=0.4),
        evaluate("lambert", ti, tr, pr),
    )
    lobe = evaluate("vh-rough", ti, tr, pr, slope=0.4) / evaluate("vh-rough", 0.0, 0.0, 180.0, slope=0.4)
    np.testing.assert_allclose(
        evaluate("lambert+vh-rough", ti, tr, pr, diffuse_fraction=0.0, slope=0.4), lobe
    )


@pytest.mark.parametrize(
    ("model", "truth", "seeds"),
    [
        ("lambert+vh-rough", {"diffuse_fraction": 0.7, "slope": 0.3}, 30),
        ("oren-nayar+vh-rough", {"sigma_alpha": 20.0, "diffuse_fraction": 0.6, "slope": 0.35}, 20),
    ],
)
def test_combined_parameters_are_identifiable(model, truth, seeds):
    cover = {k: 0 for k in truth}
    in50 = 0
    for seed in range(seeds):
        y, ti, tr, pr = _noisy(model, truth, 300 + seed)
        res = fit_with_misfit(model, y, None, ti, tr, pr)
        assert res.ok
        assert not [w for w in res.fit.warnings if "not identified" in w or "trade off" in w]
        for k, v in truth.items():
            ci = res.fit.params[k].ci95
            assert ci is not None, k
            cover[k] += ci[0] <= v <= ci[1]
        lo, hi = (math.log(x) for x in res.fit.params["slope"].ci95)
        c, h = 0.5 * (lo + hi), 0.5 * (hi - lo) * stats.norm.ppf(0.75) / stats.norm.ppf(0.975)
        in50 += math.exp(c - h) <= truth["slope"] <= math.exp(c + h)
    lower = stats.binom.ppf(0.025, seeds, 0.95)
    assert all(c >= lower for c in cover.values()), cover
    assert stats.binom.ppf(0.025, seeds, 0.5) <= in50 <= stats.binom.isf(0.025, seeds, 0.5)


def test_warning_when_the_lobe_is_absent():
    y, ti, tr, pr = _noisy("lambert", {}, 1)
    res = fit_with_misfit("lambert+vh-rough", y, None, ti, tr, pr)
    assert any("do not need the lobe" in w for w in res.fit.warnings)


def test_warning_when_the_diffuse_term_is_absent():
    y, ti, tr, pr = _noisy("lambert+vh-rough", {"diffuse_fraction": 0.0, "slope": 0.3}, 2)
    res = fit_with_misfit("lambert+vh-rough", y, None, ti, tr, pr)
    assert any("do not need the diffuse term" in w for w in res.fit.warnings)
