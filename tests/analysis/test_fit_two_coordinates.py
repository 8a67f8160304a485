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


def _same_steps(fast, ref) -> None:
    """Two solvers took the same steps: the same evaluations and convergence, chi^2 within 1e-10
    relative, the same parameters, values within 1e-6 standard errors, errors within 1e-6."""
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


@pytest.mark.parametrize("model,truth,fixed", CASES)
@pytest.mark.parametrize("rel,seed", [(0.001, 11), (0.02, 12)])
def test_float_port_matches_the_array_levenberg_marquardt(monkeypatch, synth, model, truth, fixed, rel, seed):
    y, se = synth.noisy_curve(model, ANGLES, truth, rel, seed)
    fast = fit_model(model, y, se, ANGLES, fixed=fixed)
    monkeypatch.setattr(problem_module, "TWO_IN_FLOATS", False)
    ref = fit_model(model, y, se, ANGLES, fixed=fixed)
    _same_steps(fast, ref)


COMPILED_CASES = [  # models with a compiled form (registry `compiled`), co-located and bistatic
    ("vh-series", {"sigma": 0.08, "T": 0.4, "wavelength": 0.4}, {"wavelength": 0.4}, None),
    ("vh-series", {"sigma": 0.02, "T": 0.3, "wavelength": 0.5}, {"wavelength": 0.5}, None),
    ("vh-series", {"sigma": 0.3, "T": 0.5, "wavelength": 0.55}, {"wavelength": 0.55}, 22.5),
    ("bk-series", {"sigma": 0.05, "T": 0.3, "wavelength": 0.45}, {"wavelength": 0.45}, None),
    ("vh-series-exp", {"sigma": 0.06, "T": 0.5, "wavelength": 0.4}, {"wavelength": 0.4}, 10.0),
]


def _bistatic(camera: float | None) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """(theta_i, theta_r, phi_r) of a rig whose camera sits `camera` deg from the light in the
    plane of incidence (None: co-located)."""
    if camera is None:
        return ANGLES, None, None
    ti = ANGLES[ANGLES + camera <= 85.0]
    return ti, ti + camera, 180.0


@pytest.mark.parametrize("model,truth,fixed,camera", COMPILED_CASES)
@pytest.mark.parametrize("rel,seed", [(0.001, 21), (0.03, 22)])
def test_compiled_solver_matches_the_float_port(monkeypatch, model, truth, fixed, camera, rel, seed):
    """The compiled solver (analysis/fitting/compiled.py) takes the float port's steps: the same
    evaluations, chi^2 within 1e-10 relative, values within 1e-6 standard errors."""
    from analysis.models import evaluate

    assert _problem(model, fixed).compiled() is not None  # else both sides below are the Python path
    ti, tr, phi = _bistatic(camera)
    f = evaluate(model, ti, tr, 180.0 if phi is None else phi, **truth)
    f = f / f.max()
    sd = rel * (0.15 + f)
    y = f + np.random.default_rng(seed).normal(0.0, sd)
    fast = fit_model(model, y, sd, ti, tr, phi, fixed=fixed)
    monkeypatch.setattr(problem_module, "COMPILED", False)
    ref = fit_model(model, y, sd, ti, tr, phi, fixed=fixed)
    _same_steps(fast, ref)


def _problem(model: str, fixed: dict) -> problem_module.Problem:
    from analysis.fitting.fit import _parameters, model_spec
    from analysis.models import prepare

    ps = _parameters(model_spec(model), fixed)
    ones = np.ones(ANGLES.size)
    return problem_module.Problem(prepare(model, ANGLES[:, None]), ones, ones, ps)


def test_compiled_solver_only_where_the_registry_gives_a_compiled_form():
    """vh-series (a `compiled` registry entry, two free coordinates) gets the compiled solver;
    corrected-bk and fresnel-series (none) and vh-series with three free coordinates keep the
    Python path."""
    assert _problem("vh-series", {"wavelength": 0.4}).compiled() is not None
    assert _problem("corrected-bk", {}).compiled() is None
    assert _problem("fresnel-series", {"wavelength": 0.4, "n": 1.5}).compiled() is None
    assert _problem("vh-series", {}).compiled() is None


def test_no_compiled_solver_means_the_python_path(monkeypatch, synth, tmp_path):
    """Where the solver cannot be built (here: a build that fails) the fit warns once and takes the
    Python path, with the same answer."""
    from analysis.fitting import compiled, compiled_lm

    model, truth, fixed = CASES[1]
    y, se = synth.noisy_curve(model, ANGLES, truth, 0.01, 5)
    ref = fit_model(model, y, se, ANGLES, fixed=fixed)

    def broken(*args: object) -> None:
        raise OSError("no C compiler")

    monkeypatch.setattr(compiled, "_SOLVERS", {})
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiled_lm, "make_lm2", broken)
    with pytest.warns(UserWarning, match="compiled solver unavailable"):
        got = fit_model(model, y, se, ANGLES, fixed=fixed)
    assert got.evaluations == ref.evaluations
    assert got.chi2 == pytest.approx(ref.chi2, rel=1e-10)


def test_a_cached_compiled_solver_does_not_import_numba(synth):
    """A process fitting vh-series with the solver already built loads its extension module and
    imports neither numba nor its cache (a cold `gonio analyze` pays no JIT)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    model, truth, fixed = CASES[1]
    y, se = synth.noisy_curve(model, ANGLES, truth, 0.01, 7)
    fit_model(model, y, se, ANGLES, fixed=fixed)  # builds the module if this installation has none
    code = ("import sys, numpy as np; from analysis.fitting import fit_model; "
            f"r = fit_model({model!r}, np.array({y.tolist()!r}), np.array({se.tolist()!r}), "
            f"np.arange(0.0, 86.0, 5.0), fixed={fixed!r}); "
            "print('numba' in sys.modules, any(k.startswith('fit_lm2_aot_') for k in sys.modules), "
            "repr(r.chi2))")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root,
                         env={**os.environ, "PYTHONPATH": str(root)}).stdout.split()
    assert out[:2] == ["False", "True"]  # no numba; the compiled solver loaded
    assert float(out[2]) == pytest.approx(fit_model(model, y, se, ANGLES, fixed=fixed).chi2, rel=1e-12)


@pytest.mark.parametrize("fixed", [{"wavelength": 0.4}, {}, {"wavelength": 0.5, "sigma": 0.1}])
@pytest.mark.parametrize("tol", [1e-6, 1e-15])
def test_compiled_grid_costs_match_the_python_costs(monkeypatch, synth, fixed, tol):
    """The start grid's chi^2 from compiled code (Problem.grid_costs with a compiled form) equals
    the Python model's and costs' within rounding, for one, two and three free coordinates."""
    from analysis.fitting.fit import _parameters, model_spec
    from analysis.models import prepare

    y, se = synth.noisy_curve("vh-series", ANGLES, {"sigma": 0.08, "T": 0.4, "wavelength": 0.4}, 0.01, 3)
    ps = _parameters(model_spec("vh-series"), fixed)
    prob = problem_module.Problem(prepare("vh-series", ANGLES[:, None]), y, se, ps)
    assert prob._context() is not None  # the compiled costs exist (else both sides are Python's)
    lo, hi = prob.lower, np.minimum(prob.upper, prob.lower + 20.0)
    grid = lo + (hi - lo) * np.random.default_rng(4).random((60, lo.size))
    fast = prob.grid_costs(grid, tol)
    assert prob.evaluations == 60
    monkeypatch.setattr(problem_module, "COMPILED", False)
    ref = prob.grid_costs(grid, tol)
    assert np.all(fast[ref >= problem_module.BAD_COST] == problem_module.BAD_COST)
    ok = ref < problem_module.BAD_COST
    assert ok.sum() > 30
    np.testing.assert_allclose(fast[ok], ref[ok], rtol=1e-12)


def test_the_install_step_builds_every_compiled_form():
    """problem.compiled_targets (what `python -m analysis.prebuild` builds) names one module per distinct
    compiled form of the registry (the B-K series: Gaussian and exponential correlation), and each
    is available."""
    from analysis import aot
    from analysis.models import REGISTRY

    forms = {(s.compiled.module, s.compiled.function) for s in REGISTRY.values() if s.compiled is not None}
    assert len(forms) == 2
    targets = problem_module.compiled_targets()
    assert len({t.path for t in targets}) == len(forms)
    for t in targets:
        assert aot.obtain(lambda t=t: t, "fit: compiled solver", "the Python path") is not None


def test_the_compiled_forms_name_the_series_kernels_own_sources():
    """The series forms' `sources` (hashed into the solver's module name) are the series kernel's
    own (bk_series_compiled.SOURCES: the kernel and its vector exp): a module added to one list
    and not the other would leave a solver built with an old kernel in use."""
    from analysis import aot
    from analysis.models import REGISTRY, bk_series_compiled

    forms = [spec.compiled for spec in REGISTRY.values() if spec.compiled is not None]
    assert forms
    for form in forms:
        assert [aot.source_file(m) for m in form.sources] == [p.resolve() for p in bk_series_compiled.SOURCES]
