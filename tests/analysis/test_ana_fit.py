"""Fits: recovery, calibrated 95 % intervals over many seeds, identifiability, regimes, ranking."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import stats

from analysis.fitting import fit_model, fit_models, rank_by_aic
from analysis.models import evaluate
from analysis.models import slope_estimate as two_image_slope

ANGLES = np.arange(0.0, 86.0, 5.0)


def _data(model, params, seed, rel=0.02, floor=0.003, angles=ANGLES):
    """Normalised measurements at the radiance level: R = f + N(0, floor + rel f), divided by R(0)."""
    f = evaluate(model, angles, **params)
    f = f / f[0]
    rng = np.random.default_rng(seed)
    sd = floor + rel * f
    r = f + rng.normal(0.0, sd)
    return angles, r / r[0], sd / r[0]


def _coverage(model, params, seeds, **kw):
    hits = 0
    for seed in range(seeds):
        th, y, se = _data(model, params, seed)
        fit = fit_model(model, y, se, th, multistart=1, **kw)
        p = fit.params["slope"]
        hits += p.ci95 is not None and p.ci95[0] <= params["slope"] <= p.ci95[1]
    return hits


def _assert_coverage(hits, n, p=0.95, alpha=0.01):
    """Equal-tailed exact binomial test of hits/n against p at level alpha: fails on intervals too
    narrow (P(X <= hits) < alpha/2) and too wide (P(X >= hits) < alpha/2). n is large enough that
    full coverage (hits = n) fails."""
    assert stats.binom.sf(n - 1, n, p) < alpha / 2, f"{n} trials cannot reject 100 % coverage"
    low, high = stats.binom.cdf(hits, n, p), stats.binom.sf(hits - 1, n, p)
    assert low >= alpha / 2, f"coverage {hits}/{n}: intervals too narrow (P(X <= hits) = {low:.2g})"
    assert high >= alpha / 2, f"coverage {hits}/{n}: intervals too wide (P(X >= hits) = {high:.2g})"


def test_coverage_check_fails_both_ways():
    for hits in (200, 198, 175):
        with pytest.raises(AssertionError):
            _assert_coverage(hits, 200)
    _assert_coverage(190, 200)


def test_calibration_vh_rough_95_percent_over_200_seeds():
    n = 200
    _assert_coverage(_coverage("vh-rough", {"slope": 0.6}, n), n)


def test_calibration_corrected_bk_95_percent_over_120_seeds():
    n = 120
    _assert_coverage(_coverage("corrected-bk", {"slope": 0.63, "n": 1.5}, n), n)


def test_noiseless_data_recovers_exactly():
    th = ANGLES
    y = evaluate("vh-rough", th, slope=0.45)
    y = y / y[0]
    fit = fit_model("vh-rough", y, np.full(th.size, 1e-3), th)
    assert fit.converged
    assert fit.params["slope"].value == pytest.approx(0.45, rel=1e-7)
    assert fit.rmse < 1e-9


def test_result_fields_are_complete_and_json_clean():
    th, y, se = _data("corrected-bk", {"slope": 0.63, "n": 1.5}, 3)
    fit = fit_model("corrected-bk", y, se, th)
    d = fit.to_dict()
    json.dumps(d, allow_nan=False)
    assert set(d["params"]) == {"scale", "slope", "n"}
    for p in d["params"].values():
        assert {"value", "stderr", "ci95"} <= set(p)
    for key in ("rmse", "aic", "bic", "converged", "warnings", "seconds", "chi2_reduced", "error_bound"):
        assert key in d
    assert d["error_bound"] is not None and d["error_bound"] > 0
    c = np.array(d["correlation"]["matrix"])
    assert c.shape == (3, 3) and np.allclose(np.diag(c), 1.0) and np.allclose(c, c.T)
    assert d["aic"] == pytest.approx(fit.chi2 + 2 * 3)
    assert d["bic"] == pytest.approx(fit.chi2 + 3 * math.log(th.size))


def test_two_image_estimate_matches_vh_rough_truth():
    y = evaluate("vh-rough", ANGLES, slope=0.7)
    assert two_image_slope(ANGLES, y / y[0]) == pytest.approx(0.7, rel=1e-6)
    assert two_image_slope(np.array([0.0]), np.array([1.0])) is None


def test_sigma_T_not_identifiable_in_very_rough_regime():
    # sigma = 5 um at lambda 0.4 um: g = (4 pi 5 / 0.4)^2 ~ 2.5e4 at normal incidence
    th, y, se = _data("vh-series", {"sigma": 5.0, "T": 10.0, "wavelength": 0.4}, 1)
    fit = fit_model("vh-series", y, se, th, fixed={"wavelength": 0.4})
    assert "sigma" not in fit.params and "T" not in fit.params
    assert set(fit.non_identifiable) == {"sigma", "T"}
    assert any("not separately identifiable" in w for w in fit.warnings)
    p = fit.params["slope"]
    assert p.ci95 is not None and p.ci95[0] <= 0.5 <= p.ci95[1]


def test_sigma_T_identifiable_in_moderate_regime():
    # sigma = 0.05 um: g ~ 2.5 at normal incidence, the series shape depends on sigma and T apart
    truth = {"sigma": 0.05, "T": 0.25, "wavelength": 0.4}
    th, y, se = _data("vh-series", truth, 2, rel=0.002, floor=1e-4)
    fit = fit_model("vh-series", y, se, th, fixed={"wavelength": 0.4})
    assert not fit.non_identifiable
    for name in ("sigma", "T", "slope"):
        p = fit.params[name]
        assert p.ci95[0] <= {**truth, "slope": 0.2}[name] <= p.ci95[1], name
    assert fit.params["T"].derived and fit.g_range is not None


def test_slight_form_outside_its_regime_warns():
    th, y, se = _data("vh-series", {"sigma": 1.0, "T": 2.0, "wavelength": 0.4}, 4)
    fits = fit_models(["vh-slight", "vh-series", "vh-rough"], y, se, th, fixed={"wavelength": 0.4})
    assert any("slightly-rough form" in w for w in fits["vh-slight"].warnings)
    assert not any("very-rough closed form" in w for w in fits["vh-rough"].warnings)


def test_ranking_prefers_the_true_model():
    th, y, se = _data("corrected-bk", {"slope": 0.63, "n": 1.5}, 5)
    fits = fit_models(["lambert", "vh-rough", "corrected-bk", "oren-nayar"], y, se, th)
    ranking = rank_by_aic(fits)
    assert ranking[0][0] == "corrected-bk" and ranking[0][2] == 0.0
    assert [r[1] for r in ranking] == sorted(r[1] for r in ranking)


def test_unknown_model_and_bad_input():
    with pytest.raises(ValueError, match="unknown model"):
        fit_models(["no-such-model"], np.ones(ANGLES.size), np.ones(ANGLES.size), ANGLES)
    with pytest.raises(ValueError, match="positive"):
        fit_model("lambert", [1.0, 0.9], [0.1, 0.0], [0.0, 10.0])
    with pytest.raises(ValueError, match="non-finite"):
        fit_model("lambert", [1.0, float("nan")], [0.1, 0.1], [0.0, 10.0])


def test_too_few_points_give_no_interval_not_nan():
    fit = fit_model("corrected-bk", [1.0, 0.7], [0.01, 0.01], [0.0, 30.0])
    assert fit.dof < 0
    assert all(p.stderr is None and p.ci95 is None for p in fit.params.values())
    assert any("degrees of freedom" in w for w in fit.warnings)
    json.dumps(fit.to_dict(), allow_nan=False)


def test_lambert_scale_only_is_linear():
    th = ANGLES
    y = np.cos(np.radians(th)) * 0.8
    fit = fit_model("lambert", y, np.full(th.size, 0.01), th)
    assert fit.params["scale"].value == pytest.approx(0.8, rel=1e-12)
    assert fit.dof == th.size - 1


@settings(max_examples=15, deadline=None)
@given(
    y=st.lists(st.floats(-0.2, 3.0), min_size=4, max_size=18),
    se=st.floats(1e-6, 0.5),
    model=st.sampled_from(["vh-rough", "oren-nayar", "wolff"]),
)
@example(y=[0.0, 0.0, 2.2250738585e-313, 0.0], se=0.5, model="vh-rough")  # a subnormal singular value
def test_any_data_gives_a_json_clean_result(y, se, model):
    th = ANGLES[: len(y)]
    fit = fit_model(model, y, np.full(len(y), se), th, multistart=1, max_evaluations=200)
    text = json.dumps(fit.to_dict(), allow_nan=False)
    assert "NaN" not in text and "Infinity" not in text
    for p in fit.params.values():
        assert math.isfinite(p.value)
        assert p.ci95 is None or p.ci95[0] <= p.value <= p.ci95[1] or p.at_bound


def test_batched_model_calls_match_single_calls_on_the_fit_grid():
    """The fit evaluates many parameter sets in one call; that must equal one call per set."""
    from analysis.fitting.fit import _grid, _parameters, model_spec
    from analysis.fitting.problem import Problem
    from analysis.models import prepare

    y = evaluate("vh-series", ANGLES, sigma=2.0, T=4.0, wavelength=0.4)
    spec = model_spec("vh-series")
    ps = _parameters(spec, {"wavelength": 0.4})
    grid, _ = _grid(ps, spec, {"slope": (0.5,)})
    prob = Problem(prepare("vh-series", ANGLES[:, None]), y / y[0], np.full(ANGLES.size, 0.01), ps)
    batched = prob.shapes(grid)
    single = np.column_stack([prob.shapes(u[None, :])[:, 0] for u in grid])
    assert np.all(np.isfinite(batched))
    assert np.allclose(batched, single, rtol=1e-12, atol=0.0)


def test_bidirectional_noiseless_fit_is_exact_and_predict_follows_the_geometry():
    from analysis.models import measurement_angles

    ti, tr, phi = measurement_angles("bistatic", 30.0, ANGLES)
    y = evaluate("corrected-bk", ti, tr, phi, slope=0.5, n=1.6)
    fit = fit_model("corrected-bk", y / y[0], np.full(ANGLES.size, 1e-3), ti, tr, phi)
    assert fit.params["slope"].value == pytest.approx(0.5, rel=1e-7)
    assert fit.params["n"].value == pytest.approx(1.6, rel=1e-6)
    np.testing.assert_allclose(fit.predict(ti, tr, phi), fit.predicted, rtol=1e-12)
    assert not fit.colocated and fit.to_dict()["theta_r_deg"] == pytest.approx(tr.tolist())
    # the co-located prediction is a different curve: the geometry matters
    assert not np.allclose(fit.predict(ti), fit.predicted, rtol=1e-3)


def test_unscaled_covariance_takes_the_stderr_as_true():
    th, y, se = _data("vh-rough", {"slope": 0.6}, 7)
    big = fit_model("vh-rough", y, se / 3.0, th)  # errors claimed 3x too small: chi^2/dof ~ 9
    unscaled = fit_model("vh-rough", y, se / 3.0, th, covariance_mode="unscaled")
    assert big.chi2_reduced > 3.0
    w_scaled = big.params["slope"].ci95[1] - big.params["slope"].ci95[0]
    w_unscaled = unscaled.params["slope"].ci95[1] - unscaled.params["slope"].ci95[0]
    assert w_unscaled < w_scaled / 2.0
    assert unscaled.to_dict()["covariance"] == "unscaled"


def test_fit_report_is_plain_text_with_every_parameter():
    th, y, se = _data("corrected-bk", {"slope": 0.63, "n": 1.5}, 3)
    text = fit_model("corrected-bk", y, se, th).fit_report()
    assert text.startswith("[[Model]] fresnel-rough (as corrected-bk)")
    for token in (
        "[[Fit Statistics]]",
        "[[Variables]]",
        "slope",
        "n ",
        "scale",
        "reduced chi-sq",
        "co-located",
    ):
        assert token in text
