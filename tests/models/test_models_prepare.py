"""`prepare`: a model bound to one geometry equals `evaluate` at that geometry, for every model."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.models import REGISTRY, evaluate, measurement_angles, prepare
from analysis.models.geometry import geometry

STAGE = np.arange(0.0, 86.0, 5.0)
GEOMETRIES = {
    "colocated": (STAGE, None, 180.0),
    "bistatic-22.5": measurement_angles("bistatic", 22.5, STAGE),
    "bistatic-45": measurement_angles("bistatic", 45.0, STAGE),
    "normal": measurement_angles("normal", 0.0, STAGE),
    "grazing": (np.array([0.0, 45.0, 90.0]), np.array([90.0, 30.0, 90.0]), np.array([180.0, 0.0, 0.0])),
}


def _params(spec, rng):
    out = {}
    for p in spec.params:
        lo, hi = p.lower, min(p.upper, 10.0 * max(p.default, 1e-3))
        out[p.name] = float(rng.uniform(max(lo, 0.05 * p.default), hi)) if p.name != "wavelength" else 0.5
    return out


def normal_of(x: np.ndarray) -> np.ndarray:
    """Where x is a finite normal double (where the forms are held to the reference)."""
    return np.isfinite(x) & (np.abs(x) > 1e-290)


@pytest.mark.parametrize("geo", list(GEOMETRIES))
@pytest.mark.parametrize("name", list(REGISTRY))
def test_prepared_model_equals_evaluate(name: str, geo: str) -> None:
    rng = np.random.default_rng(7)
    ti, tr, phi = GEOMETRIES[geo]
    f = prepare(name, ti, tr, phi)
    for _ in range(3):
        params = _params(REGISTRY[name], rng)
        want = evaluate(name, ti, tr, phi, **params)
        with np.errstate(all="ignore"):
            got = f(**params)
            # evaluate runs the prepared form too: both are held to the reference implementation
            ref = REGISTRY[name].func(geometry(ti, tr, phi), **params)
        ref = np.broadcast_to(ref, want.shape)
        np.testing.assert_allclose(want[normal_of(ref)], ref[normal_of(ref)], rtol=2e-12, atol=0.0)
        normal = np.isfinite(want) & (np.abs(want) > 1e-290)
        assert np.array_equal(np.isfinite(got), np.isfinite(want)) or not np.all(np.isfinite(want))
        np.testing.assert_allclose(got[normal], want[normal], rtol=2e-12, atol=0.0)


def test_prepared_model_broadcasts_parameter_batches() -> None:
    f = prepare("corrected-bk", STAGE[:, None])
    slopes = np.array([0.2, 0.6, 1.4])
    batch = f(slope=slopes, n=1.5)
    assert batch.shape == (STAGE.size, 3)
    for j, m in enumerate(slopes):
        np.testing.assert_allclose(batch[:, j], evaluate("corrected-bk", STAGE, slope=m, n=1.5), rtol=1e-13)


def test_measurement_angles_of_each_rig() -> None:
    ti, tr, phi = measurement_angles("colocated", 30.0, [0.0, 40.0])
    assert ti.tolist() == [0.0, 40.0] and tr.tolist() == [0.0, 40.0] and phi.tolist() == [180.0, 180.0]
    ti, tr, phi = measurement_angles("bistatic", 22.5, [0.0, 10.0, 22.5, 60.0])
    assert tr.tolist() == [22.5, 12.5, 0.0, 37.5]
    assert phi.tolist() == [180.0, 0.0, 180.0, 180.0]  # opposite sides of the normal at 0 < theta < alpha
    ti, tr, phi = measurement_angles("normal", 0.0, [0.0, 45.0, 90.0])
    assert tr.tolist() == [0.0, 0.0, 0.0] and ti.tolist() == [0.0, 45.0, 90.0]
    with pytest.raises(ValueError, match="geometry.rig"):
        measurement_angles("sideways", 0.0, [0.0])
