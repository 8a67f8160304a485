"""The multistart reaches the global minimum where a weakly determined parameter has several basins."""

import numpy as np

from analysis.fitting import fit_model
from analysis.models import evaluate


def test_fit_reaches_the_global_minimum_when_only_mid_angles_are_valid():
    """fresnel-rough seen at 35-70 deg only (0-30 saturated, grazing black): the two-image guess
    is poor there, and a start grid too coarse in slope sent every start into the n -> 1 basin
    (chi^2 143 against 1.8 at the truth, sim-wallpaper). The fit must reach the global minimum of
    the chi^2 profile over n."""
    th = np.arange(35.0, 71.0, 5.0)
    f = evaluate("fresnel-rough", th, slope=0.6, n=1.5)
    y = f / f[1]
    se = np.maximum(2e-3 * y, 3e-6)  # about the wallpaper session's relative errors
    y = y + np.random.default_rng(7).normal(0.0, se)
    fit = fit_model("corrected-bk", y, se, th, fixed={"wavelength": 0.55})
    profile = [fit_model("corrected-bk", y, se, th, fixed={"wavelength": 0.55, "n": n}).chi2
               for n in np.linspace(1.01, 3.0, 200)]
    assert fit.chi2 <= min(profile) * (1 + 1e-6) + 1e-9, (fit.chi2, min(profile))
