"""Every registry model against an independent 30-digit mpmath evaluation of its equation.

Relative error <= the registry's documented error_bound (<= 1e-12) wherever the reference is a
normal double, error_bound_grazing (<= 1e-9) within 0.1 deg of 90 deg.
Sample points are vectorised through ``evaluate`` in one call per model.
"""

from __future__ import annotations

import sys
import zlib
from pathlib import Path

import mpmath as mp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import model_reference as ref  # noqa: E402

from analysis.models import REGISTRY, evaluate  # noqa: E402
from analysis.models.geometry import geometry  # noqa: E402

TINY, HUGE = 1e-300, 1e300


def _angles(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mixed co-located and general geometries, with 0, 45 and near-grazing angles included."""
    ti = rng.uniform(0.0, 89.99, n)
    ti[:8] = [0.0, 45.0, 60.0, 89.9, 89.95, 89.99, 89.999, 30.0]
    tr = ti.copy()
    phi = np.full(n, 180.0)
    gen = np.arange(n) % 3 == 2  # a third of the points in a general geometry
    tr[gen] = rng.uniform(0.0, 89.99, gen.sum())
    phi[gen] = rng.uniform(0.0, 360.0, gen.sum())
    return ti, tr, phi


def _params(name: str, rng: np.random.Generator, ti, tr, phi, n: int) -> dict[str, np.ndarray]:
    spec = REGISTRY[name]
    out: dict[str, np.ndarray] = {}
    names = spec.param_names
    if "sigma_alpha" in names:
        out["sigma_alpha"] = rng.uniform(0.0, 90.0, n)
        out["sigma_alpha"][:3] = [0.0, 90.0, 20.0]
    if "n" in names:
        out["n"] = rng.uniform(1.0001, 3.0, n)
        out["n"][:2] = [1.5, 1.0001]
    if "diffuse_fraction" in names:
        out["diffuse_fraction"] = rng.uniform(0.0, 1.0, n)
        out["diffuse_fraction"][:2] = [0.0, 1.0]
    if "slope" in names:
        out["slope"] = 10 ** rng.uniform(-2.0, 1.0, n)
    if "sigma" in names:
        lam = rng.uniform(0.4, 1.0, n)
        s = np.cos(np.deg2rad(ti)) + np.cos(np.deg2rad(tr))
        top = 6.0 if "series" in name else 2.0  # g up to 1e8: test_bk_series_engine.py
        g = 10 ** rng.uniform(-8.0, top, n)
        out["sigma"] = np.minimum(np.sqrt(g) * lam / (2 * np.pi * s), 5e3)
        out["T"] = np.minimum(out["sigma"] * 10 ** rng.uniform(-1.0, 1.5, n), 1e5)  # slopes 0.03 .. 10
        out["wavelength"] = lam
    return out


MODELS = sorted(REGISTRY)


@pytest.mark.parametrize("path", ["evaluate", "reference"])
@pytest.mark.parametrize("name", MODELS)
def test_model_matches_mpmath(name: str, path: str) -> None:
    """`evaluate` (the prepared form, the reference where the form does not apply) and the reference
    implementation itself, both against mpmath."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    n = 18 if "series" in name else 60
    ti, tr, phi = _angles(rng, n)
    params = _params(name, rng, ti, tr, phi, n)
    if path == "evaluate":
        got = evaluate(name, ti, tr, phi, **params)
    else:
        got = np.broadcast_to(REGISTRY[name].func(geometry(ti, tr, phi), **params), (n,))
    assert got.shape == (n,)
    assert np.all(np.isfinite(got)) and np.all(got >= 0)
    checked = 0
    for i in range(n):
        p = {k: float(v[i]) for k, v in params.items()}
        r = ref.model(name, float(ti[i]), float(tr[i]), float(phi[i]), p)
        if not (TINY < abs(r) < HUGE):
            continue
        # the registry's documented bound (itself within the 1e-12 / 1e-9 targets)
        spec = REGISTRY[name]
        tol = spec.error_bound_grazing if max(ti[i], tr[i]) > 89.9 else spec.error_bound
        assert tol <= (1e-9 if max(ti[i], tr[i]) > 89.9 else 1e-12)
        err = float(abs(mp.mpf(float(got[i])) / r - 1))
        assert err <= tol, f"{name} at ti={ti[i]}, tr={tr[i]}, phi={phi[i]}, {p}: rel err {err:.3g}"
        checked += 1
    assert checked >= n // 3


@pytest.mark.parametrize("name", ["lambert", "oren-nayar", "wolff", "wolff-nayar-oren", "vh-rough",
                                  "fresnel-rough", "vh-series", "fresnel-slight"])
def test_colocated_90_degrees_is_the_finite_limit(name: str) -> None:
    """At theta = 90 deg (co-located) these models have a finite limit; it is returned exactly."""
    params = {"sigma_alpha": 30.0, "n": 1.5, "slope": 0.5, "sigma": 0.05, "T": 1.0, "wavelength": 0.5}
    spec = REGISTRY[name]
    p = {k: v for k, v in params.items() if k in spec.param_names}
    v90 = float(evaluate(name, 90.0, **p))
    near = float(evaluate(name, 90.0 - 1e-7, **p))
    if name == "oren-nayar":
        a, b = 1 - 0.5 * np.deg2rad(30) ** 2 / (np.deg2rad(30) ** 2 + 0.33), 0.45 * np.deg2rad(30) ** 2 / (
            np.deg2rad(30) ** 2 + 0.09)
        assert v90 == pytest.approx(b, rel=1e-15) and a > 0  # limb brightening: B
    else:
        assert v90 == 0.0
    assert abs(near - v90) < 1e-6
