"""`evaluate`: it remembers small checked geometries only and never skips a check on new angles;
combined models at their divergence."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.models import geometry, prepare, registry
from analysis.models.registry import evaluate


def test_small_geometries_are_remembered_large_ones_are_not():
    registry._BOUND_CACHE.clear()
    small = np.linspace(0.0, 85.0, 18)
    a = evaluate("vh-rough", small, slope=0.4)
    assert len(registry._BOUND_CACHE) == 1
    assert np.array_equal(evaluate("vh-rough", small, slope=0.4), a)
    assert len(registry._BOUND_CACHE) == 1
    large = np.linspace(0.0, 85.0, registry._BOUND_CACHE_MAX_POINTS + 1)
    b = evaluate("vh-rough", large, slope=0.4)
    assert len(registry._BOUND_CACHE) == 1 and b.shape == large.shape
    for k in range(registry._BOUND_CACHE_SIZE + 5):  # the oldest entries make room
        evaluate("lambert", [float(k) / 2.0])
    assert len(registry._BOUND_CACHE) == registry._BOUND_CACHE_SIZE


def test_a_bad_angle_after_a_good_one_is_still_refused():
    evaluate("lambert", [10.0, 20.0])
    with pytest.raises(ValueError, match="theta_i"):
        evaluate("lambert", [10.0, 91.0])
    with pytest.raises(ValueError, match="theta_i"):
        evaluate("lambert", [10.0, float("nan")])


@pytest.mark.parametrize("name", ["lambert+vh-rough", "oren-nayar+vh-rough"])
def test_a_combined_model_without_its_lobe_has_no_divergence(name):
    """Hypothesis found 0 * inf at theta_i = theta_r = 90 deg forward with diffuse_fraction 1: the
    lobe has no weight there, so the value is the diffuse model's (0), with the lobe's inf kept for
    every d < 1."""
    assert evaluate(name, 90.0, 90.0, 0.0, diffuse_fraction=1.0, slope=0.001) == 0.0
    assert evaluate(name, 90.0, 90.0, 0.0, diffuse_fraction=0.5, slope=0.001) == np.inf


def _params_at_bounds(spec: registry.ModelSpec, rng: np.random.Generator) -> list[dict[str, float]]:
    """Each parameter at its lower bound, its upper bound and a random value inside."""
    sets = []
    for pick in ("lower", "upper", "random"):
        sets.append({p.name: (p.lower if pick == "lower" else p.upper if pick == "upper"
                              else float(rng.uniform(p.lower, p.upper))) for p in spec.params})
    return sets


@pytest.mark.parametrize("name", [n for n, s in registry.REGISTRY.items() if s.form_normal_off_grazing])
def test_a_form_declared_normal_off_grazing_is_normal_and_silent_there(name):
    """The claim `evaluate` relies on to skip its result check: away from 90 deg (down to 1e-9 deg
    from it), for parameters anywhere in their bounds, every value is a finite normal double and no
    floating-point warning is raised (errstate raise)."""
    spec = registry.REGISTRY[name]
    rng = np.random.default_rng(11)
    near = 90.0 - np.array([1e-9, 1e-6, 1e-3])
    ti = np.concatenate([rng.uniform(0.0, 90.0, 300), near, [0.0, 45.0]])
    tr = np.concatenate([rng.uniform(0.0, 90.0, 300), near[::-1], [0.0, 89.0]])
    phi = rng.uniform(-360.0, 360.0, ti.size)
    geos = [geometry(ti), geometry(ti, tr, phi), geometry(ti, 0.0, 180.0)]
    for geo in geos:
        assert geo.no_grazing
        for params in _params_at_bounds(spec, rng):
            with np.errstate(all="raise"):
                form = spec.form(geo)
                assert form is not None
                out = form(**params)
            assert np.all((out >= np.finfo(float).tiny) & (out < np.inf)), (name, params)


@pytest.mark.parametrize("name", ["lambert", "oren-nayar", "wolff", "vh-rough", "fresnel-slight"])
def test_evaluate_at_a_new_geometry_equals_the_remembered_one_and_owns_its_result(name):
    """A new geometry (memo cleared), the same geometry remembered, and the prepared model give
    bitwise equal results; each call returns a new array (changing it changes no later call)."""
    angles = np.arange(0.0, 86.0, 5.0)
    registry._BOUND_CACHE.clear()
    first = evaluate(name, angles)
    first_copy = first.copy()
    first[:] = -1.0
    again = evaluate(name, angles)  # remembered
    registry._BOUND_CACHE.clear()
    fresh = evaluate(name, angles)

    prepared = prepare(name, angles)()
    for x in (again, fresh, prepared):
        assert x.tobytes() == first_copy.tobytes()
    assert again is not fresh


def test_a_grazing_angle_still_takes_the_reference_limit():
    """Lambert and Oren-Nayar at theta_i = 90 deg: the value 0 of the reference, the rest as before."""
    registry._BOUND_CACHE.clear()
    angles = np.array([0.0, 60.0, 90.0])
    assert evaluate("lambert", angles)[2] == 0.0
    assert evaluate("oren-nayar", angles, sigma_alpha=30.0)[2] >= 0.0
    assert np.array_equal(evaluate("lambert", angles)[:2], evaluate("lambert", angles[:2]))


def test_angle_and_parameter_errors_are_unchanged():
    registry._BOUND_CACHE.clear()
    for bad in (-1e-300, 90.0000000001, np.inf, -np.inf, np.nan):
        with pytest.raises(ValueError, match=r"theta_i must be in \[0, 90\] degrees"):
            evaluate("lambert", [10.0, bad])
        with pytest.raises(ValueError, match=r"theta_r must be in \[0, 90\] degrees"):
            evaluate("vh-rough", [10.0, 20.0], [5.0, bad], slope=0.3)
    with pytest.raises(ValueError, match=r"phi_r must be in \[-360, 360\] degrees"):
        evaluate("vh-rough", [10.0], [5.0], [np.nan], slope=0.3)
    with pytest.raises(ValueError, match=r"parameter slope must be in"):
        evaluate("vh-rough", [10.0], slope=np.nan)
    with pytest.raises(ValueError, match=r"has no parameter 'slop'"):
        evaluate("vh-rough", [10.0], slop=0.3)
    with pytest.raises(ValueError, match="do not broadcast"):
        evaluate("vh-rough", [10.0, 20.0], [1.0, 2.0, 3.0], slope=0.3)
    with pytest.raises(ValueError, match="do not broadcast"):
        evaluate("vh-rough", np.zeros((3, 2)), slope=np.full(4, 0.3))


def test_the_result_check_refuses_every_value_that_is_not_a_finite_normal_double():
    tiny = np.finfo(float).tiny
    assert registry._all_normal(np.array([tiny, 1.0, 1e150]))
    assert registry._all_normal(np.array([]))
    assert registry._all_normal(np.float64(0.5))
    for bad in (tiny / 2.0, 0.0, -0.0, -1.0, np.inf, -np.inf, np.nan):
        assert not registry._all_normal(np.array([1.0, bad, 2.0])), bad
        assert not registry._all_normal(np.full((2, 2), bad)), bad
