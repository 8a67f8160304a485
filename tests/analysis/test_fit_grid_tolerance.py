"""The start grid of a B-K series model is costed at a looser series tolerance (fit.GRID_SERIES_TOL,
PreparedModel.at_series_tolerance): it only ranks the starts, and changes no answer. Seeds other
than the fit bench's."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.fitting import fit as fit_module
from analysis.fitting import fit_model
from analysis.models import evaluate, prepare

ANGLES = np.arange(0.0, 86.0, 5.0)
CASES = [  # (model, truth, fixed)
    ("vh-series", {"sigma": 0.08, "T": 0.4, "wavelength": 0.4}, {"wavelength": 0.4}),
    ("vh-series", {"sigma": 0.3, "T": 2.0, "wavelength": 0.55}, {"wavelength": 0.55}),
    ("vh-series", {"sigma": 0.05, "T": 0.1, "wavelength": 0.55}, {"wavelength": 0.55}),
    ("fresnel-series", {"sigma": 0.06, "T": 0.3, "wavelength": 0.5, "n": 1.5}, {"wavelength": 0.5, "n": 1.5}),
]


def _same_answer(fast, ref):
    """chi^2 equal within 1e-9 relative (never worse by more), the parameters within 1e-4 of a
    standard error and, where every parameter is identifiable, their errors within 1e-4 relative.
    A flat valley (sigma not identifiable, reported as combinations): chi^2 and the identified
    values alone (their errors there depend on where along the valley the optimum stops: slope's
    moved by 8 % on one seed, either way from the very-rough closed form's)."""
    assert fast.ok and ref.ok
    assert fast.chi2 <= ref.chi2 * (1.0 + 1e-9) + 1e-12
    assert fast.chi2 == pytest.approx(ref.chi2, rel=1e-9, abs=1e-12)
    assert set(fast.params) == set(ref.params)
    assert set(fast.non_identifiable) == set(ref.non_identifiable)
    for name, p in ref.params.items():
        if ref.non_identifiable and not p.stderr:
            continue  # a flat valley's unidentified scale (it trades against sigma)
        q = fast.params[name]
        scale = p.stderr if p.stderr else abs(p.value)
        assert abs(q.value - p.value) <= 1e-4 * scale, name
        if p.stderr and not ref.non_identifiable:
            assert q.stderr == pytest.approx(p.stderr, rel=1e-4), name


# CASES[1] at seed 103 is a flat valley whose chi^2 still creeps down as sigma -> its bound (very
# rough, g >> 1): the optimiser stops where a step gains < 1e-10 relative, so where along the valley
# it stops depends on its path, down to rounding. It passed before SERIES4/SERIES5's stride changes,
# then was a strict xfail (the Python solver: chi^2 1.06e-9 relative above the 1e-15 grid's, 490
# against 413 evaluations); with the compiled solver (analysis/fitting/compiled.py, sums rounded in
# another order) both grids take the same 413 evaluations and agree to 5.6e-11 relative. With
# SERIES6's blocked kernel both solvers pass it (measured: compiled 2.9e-11, Python 4.4e-12
# relative). It is kept with the others under the same limits; a change of the series' rounding
# can move it again.
PAIRS = [(*case, rel, seed) for rel, seed in [(0.001, 101), (0.01, 102), (0.1, 103)] for case in CASES]


@pytest.mark.parametrize("model,truth,fixed,rel,seed", PAIRS)
def test_grid_series_tolerance_keeps_the_answer(monkeypatch, synth, model, truth, fixed, rel, seed):
    y, se = synth.noisy_curve(model, ANGLES, truth, rel, seed)
    fast = fit_model(model, y, se, ANGLES, fixed=fixed)
    monkeypatch.setattr(fit_module, "GRID_SERIES_TOL", 1e-15)
    ref = fit_model(model, y, se, ANGLES, fixed=fixed)
    _same_answer(fast, ref)


def test_series_tolerance_of_a_prepared_model():
    lam = prepare("vh-rough", ANGLES[:, None])
    assert lam.at_series_tolerance(1e-6) is lam  # a closed form: nothing to sum
    full = prepare("vh-series", ANGLES[:, None])
    loose = full.at_series_tolerance(1e-6)
    assert loose is not full
    sigma = np.geomspace(0.01, 20.0, 9)
    a = full(sigma=sigma, T=sigma / 0.3, wavelength=0.5)
    b = loose(sigma=sigma, T=sigma / 0.3, wavelength=0.5)
    np.testing.assert_array_equal(a, evaluate("vh-series", ANGLES[:, None], sigma=sigma, T=sigma / 0.3,
                                              wavelength=0.5))
    rel = np.abs(b / a - 1.0)
    assert rel.max() <= 2e-6  # ln I within ~the tolerance
    assert rel.max() > 0.0  # summed to 1e-6, not to the default 1e-15
