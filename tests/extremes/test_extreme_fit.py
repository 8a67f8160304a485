"""The fit at its extremes (issue 6): noiseless data (exact recovery, finite intervals), a single
valid angle (a clear "too few angles" result), and data that no model describes (made-up bumpy
and rising curves: every fit converges or says it did not, the JSON stays clean, and the warnings
say the fit is poor with its reduced chi^2).

All through `analysis.fitting.fit_model` / `fit_models` with the models of `analysis.config.DEFAULT_MODELS`.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from analysis.config import DEFAULT_MODELS
from analysis.fitting import fit_model, fit_models, rank_by_aic
from analysis.models import evaluate, resolve

ANGLES = np.arange(0.0, 86.0, 5.0)
LAMBDA = 0.4

# (model, true shape parameters): one per default model, each where its parameters are identifiable
NOISELESS = [
    ("lambert", {}),
    ("oren-nayar", {"sigma_alpha": 25.0}),
    ("wolff", {"n": 1.6}),
    ("wolff-nayar-oren", {"sigma_alpha": 25.0, "n": 1.6}),
    ("bk-rough", {"slope": 0.3}),
    ("vh-rough", {"slope": 0.63}),
    ("corrected-bk", {"slope": 0.63, "n": 1.5}),
    ("vh-series", {"sigma": 0.05, "T": 0.25}),
    ("fresnel-series", {"sigma": 0.05, "T": 0.25, "n": 1.5}),
]


def strict_json(obj: Any) -> str:
    text = json.dumps(obj, allow_nan=False)
    assert "NaN" not in text and "Infinity" not in text
    return text


def _has_wavelength(model: str) -> bool:
    return "wavelength" in resolve(model).param_names


def _truth_curve(model: str, params: dict[str, float]) -> np.ndarray:
    kw = {**params, **({"wavelength": LAMBDA} if _has_wavelength(model) else {})}
    f = evaluate(model, ANGLES, **kw)
    return 0.8 * f / f[0]


DEGENERATE = ("vh-slight", {"sigma": 0.017, "T": 0.3})  # g(0) = 0.29: inside the Eq. 3 regime


def test_noiseless_cases_cover_every_default_model() -> None:
    covered = {resolve(m).name for m, _ in NOISELESS} | {DEGENERATE[0]}
    assert covered == {resolve(m).name for m in DEFAULT_MODELS}


@pytest.mark.parametrize(("model", "truth"), NOISELESS, ids=[m for m, _ in NOISELESS])
def test_noiseless_data_is_recovered_exactly_with_finite_intervals(
    model: str, truth: dict[str, float]
) -> None:
    y = _truth_curve(model, truth)
    se = 0.01 * y + 1e-4
    fit = fit_model(model, y, se, ANGLES, fixed={"wavelength": LAMBDA}, multistart=4)
    assert fit.ok and fit.converged, fit.warnings
    assert fit.chi2 < 1e-8 and fit.rmse < 1e-7
    assert not fit.non_identifiable, fit.warnings
    for name, value in {**truth, "scale": None}.items():
        p = fit.params[name]
        if value is not None:
            assert p.value == pytest.approx(value, rel=1e-6), (name, p)
        assert p.stderr is not None and math.isfinite(p.stderr) and p.stderr > 0, (name, p)
        assert p.ci95 is not None and all(math.isfinite(x) for x in p.ci95), (name, p)
        assert p.ci95[0] <= p.value <= p.ci95[1]
        if value is not None:
            assert p.ci95[0] <= value <= p.ci95[1]
    assert not any("poor fit" in w for w in fit.warnings)
    strict_json(fit.to_dict())


def test_noiseless_slightly_rough_fit_reports_its_degeneracy_and_the_identifiable_combination() -> None:
    """Co-located Eq. 3 (vh) is sigma^2 T^2 cos^3 exp(-4k^2 sigma^2) exp(-k^2 (T^2 - 4 sigma^2) sin^2):
    its shape fixes only T^2 - 4 sigma^2. Exact recovery of sigma and T is impossible, so the fit
    must say so (sigma non-identifiable, T without an interval) while the curve is exact and the
    combination it can know is recovered exactly."""
    model, truth = DEGENERATE
    y = _truth_curve(model, truth)
    fit = fit_model(model, y, 0.01 * y + 1e-4, ANGLES, fixed={"wavelength": LAMBDA})
    strict_json(fit.to_dict())
    assert fit.ok and fit.converged and fit.chi2 < 1e-8
    assert "sigma" in fit.non_identifiable
    assert any("not separately identifiable" in w for w in fit.warnings)
    assert "T" not in fit.params and "T" in fit.non_identifiable  # no number pretends T alone is known
    t_fit, s_fit = fit.non_identifiable["T"], fit.non_identifiable["sigma"]
    assert t_fit**2 - 4 * s_fit**2 == pytest.approx(truth["T"] ** 2 - 4 * truth["sigma"] ** 2, rel=1e-6)
    # the identifiable combination is reported, with an interval that holds the truth
    t_eff = fit.params["T_eff"]
    true_eff = (truth["T"] ** 2 - 4 * truth["sigma"] ** 2) ** 0.5
    assert t_eff.value == pytest.approx(true_eff, rel=1e-6)
    assert t_eff.ci95 is not None and t_eff.ci95[0] <= true_eff <= t_eff.ci95[1]
    assert any("T_eff" in w for w in fit.warnings)


@pytest.mark.parametrize("model", DEFAULT_MODELS)
@pytest.mark.parametrize("angle", [0.0, 40.0])
def test_a_single_valid_angle_is_a_clear_too_few_angles_result(model: str, angle: float) -> None:
    fit = fit_model(model, [0.7], [0.01], [angle], fixed={"wavelength": LAMBDA})
    d = fit.to_dict()
    strict_json(d)
    assert fit.n_points == 1
    if len(fit.correlation_names) == 1:  # Lambert: the scale alone is determined by one point
        assert fit.ok and fit.params["scale"].value == pytest.approx(0.7 / math.cos(math.radians(angle)))
        assert fit.params["scale"].ci95 is None
        assert any("degrees of freedom" in w for w in fit.warnings)
        return
    # shape parameters cannot be fitted to one point: no made-up value is reported
    assert not fit.ok and not fit.converged
    assert fit.params == {}
    assert any("too few angles" in w for w in fit.warnings), fit.warnings
    assert "too few angles" in fit.message
    assert fit.predict(ANGLES).tolist() == [0.0] * ANGLES.size  # no NaN from a failed fit
    assert rank_by_aic({model: fit}) == []


def test_no_valid_angle_at_all() -> None:
    fit = fit_model("vh-rough", [], [], [])
    assert not fit.ok and any("no valid angles" in w for w in fit.warnings)
    strict_json(fit.to_dict())


def _bumpy(theta: np.ndarray) -> np.ndarray:
    return 1.0 + 0.4 * np.sin(np.radians(theta) * 6.0)


def _rising(theta: np.ndarray) -> np.ndarray:
    return 1.0 + 4.0 * (theta / 85.0) ** 3


@pytest.mark.parametrize("curve", [_bumpy, _rising], ids=["bumpy", "rising"])
def test_data_no_model_describes_give_clean_reports_that_say_the_fit_is_poor(curve: Any) -> None:
    y = curve(ANGLES)
    se = np.full(ANGLES.size, 0.01)
    fits = fit_models(list(DEFAULT_MODELS), y, se, ANGLES, fixed={"wavelength": LAMBDA}, multistart=2)
    assert set(fits) == set(DEFAULT_MODELS)
    for name, fit in fits.items():
        strict_json(fit.to_dict())
        assert fit.converged or any("did not converge" in w or "fit failed" in w for w in fit.warnings), name
        if not fit.ok:
            continue
        assert fit.chi2_reduced is not None and fit.chi2_reduced > 100, (name, fit.chi2_reduced)
        poor = [w for w in fit.warnings if w.startswith("poor fit")]
        assert poor, (name, fit.warnings)
        assert f"{fit.chi2_reduced:.3g}" in poor[0]
        assert np.all(np.isfinite(fit.predict(ANGLES)))
        for p in fit.params.values():
            assert math.isfinite(p.value)
            assert p.stderr is None or math.isfinite(p.stderr)
    assert rank_by_aic(fits)  # the least bad model is still ranked
