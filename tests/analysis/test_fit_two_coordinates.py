"""Two free coordinates: the Levenberg-Marquardt port in Python floats
(analysis.fitting.problem._levenberg_marquardt_2) takes the same steps as the array code it
replaces for p = 2: the same number of model evaluations, the same optimum and intervals."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.fitting import fit_model
from analysis.fitting import problem as problem_module

ANGLES = np.arange(0.0, 86.0, 5.0)
CASES = [  # (model, truth, fixed): determined problems (a flat direction has no unique path)
    ("corrected-bk", {"slope": 0.63, "n": 1.5}, {}),
    ("vh-series", {"sigma": 0.08, "T": 0.4, "wavelength": 0.4}, {"wavelength": 0.4}),
    ("vh-series", {"sigma": 0.02, "T": 0.3, "wavelength": 0.5}, {"wavelength": 0.5}),
    ("wolff-nayar-oren", {"sigma_alpha": 25.0, "n": 1.6}, {}),
    ("lambert+vh-rough", {"diffuse_fraction": 0.4, "slope": 0.3}, {}),
]


@pytest.mark.parametrize("model,truth,fixed", CASES)
@pytest.mark.parametrize("rel,seed", [(0.001, 11), (0.02, 12)])
def test_float_port_matches_the_array_levenberg_marquardt(monkeypatch, synth, model, truth, fixed, rel, seed):
    y, se = synth.noisy_curve(model, ANGLES, truth, rel, seed)
    fast = fit_model(model, y, se, ANGLES, fixed=fixed)
    monkeypatch.setattr(problem_module, "TWO_IN_FLOATS", False)
    ref = fit_model(model, y, se, ANGLES, fixed=fixed)
    assert fast.evaluations == ref.evaluations
    assert fast.converged == ref.converged
    assert fast.chi2 == pytest.approx(ref.chi2, rel=1e-10, abs=1e-12)
    assert set(fast.params) == set(ref.params)
    for name, p in ref.params.items():
        q = fast.params[name]
        scale = p.stderr if p.stderr else abs(p.value)
        assert abs(q.value - p.value) <= 1e-6 * scale, name
        if p.stderr:
            assert q.stderr == pytest.approx(p.stderr, rel=1e-6), name
