"""Fitting the registry's models to radiance at any measurement geometry.

    from analysis.fitting import fit_model
    r = fit_model("vh-rough", y, stderr, theta_i)                  # co-located
    r = fit_model("corrected-bk", y, stderr, theta_i, theta_r, phi_r, fixed={"n": 1.5})
    print(r.fit_report()); r.to_dict(); r.predict(theta_i, theta_r, phi_r)

Modules by concern: parameters.py (value, bounds, log space, vary, tied T = sigma / slope),
problem.py (variable projection of the scale, one Jacobian, Levenberg-Marquardt over the
multistart, covariance), result.py (FitResult: to_dict, fit_report, predict), identify.py
(identifiable combinations), regime.py (validity predicates), fit.py (fit_model, fit_models).
Angles in degrees (B-K convention: phi_r = 180 deg is back-scatter), lengths in micrometres.
"""

from analysis.fitting.fit import canonical_name, fit_model, fit_models, model_spec, rank_by_aic
from analysis.fitting.regime import regime_warnings
from analysis.fitting.result import FitParam, FitResult

__all__ = [
    "FitParam",
    "FitResult",
    "canonical_name",
    "fit_model",
    "fit_models",
    "model_spec",
    "rank_by_aic",
    "regime_warnings",
]
