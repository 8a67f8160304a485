"""`prepare`: a model bound to one measurement geometry, for fits and for repeated evaluation.

    f = prepare("vh-rough", theta_i=[0, 5, ..., 85])     # degrees; theta_r=None: co-located
    f(slope=0.3)                                          # -> ndarray, same as evaluate(...)

The geometry (sines, cosines and every angle-only term of the closed form) is computed and checked
once; a call only evaluates the parameter-dependent part, without validation (the fitter keeps its
parameters inside the registry's bounds; use `evaluate` for checked input). Parameters broadcast
against the geometry: with theta_i of shape (n, 1) and a parameter of shape (m,), the result is
(n, m). Omitted parameters take the registry's defaults. Closed forms use the registry entry's
`form` (prepared_forms.py); the series, and geometries with singular points (theta_i = 90 deg),
use the model's reference implementation on the precomputed geometry.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .bk_series import DEFAULT_TOL
from .geometry import ArrayLike, Geometry, geometry
from .prepared_forms import CompiledForm, SeriesBuilder
from .registry import ModelSpec, resolve


class PreparedModel:
    """A model bound to one geometry: call it with the model's parameters (natural units)."""

    __slots__ = ("_call", "_defaults", "_names", "_series", "_fast", "_tol", "geometry", "shape", "spec")

    def __init__(self, spec: ModelSpec, geo: Geometry, series_tol: float | None = None) -> None:
        """Bind `spec` to `geo` (use `prepare`); `series_tol`: `at_series_tolerance`."""
        self.spec = spec
        self.geometry = geo
        self.shape = geo.shape
        self._names = spec.param_names
        self._defaults = spec.defaults()
        if series_tol is not None and isinstance(spec.form, SeriesBuilder):
            fast = spec.form(geo, series_tol)
        else:
            fast = spec.form(geo) if spec.form is not None else None
        self._series = fast is not None and isinstance(spec.form, SeriesBuilder)
        self._tol = DEFAULT_TOL if series_tol is None else series_tol
        self._fast = fast is not None
        func = spec.func
        self._call: Callable[..., np.ndarray] = fast if fast is not None else (lambda **p: func(geo, **p))

    def __call__(self, **params: Any) -> np.ndarray:
        """The model's radiance at the bound geometry (A = rho = E0 = 1; no validation)."""
        if len(params) != len(self._names):
            params = {**self._defaults, **params}
        return self._call(**params)

    def compiled(self) -> tuple[CompiledForm, np.ndarray, float] | None:
        """(the registry entry's compiled form, its geometry rows here, the series tolerance) where
        this model evaluates the registry's form and that form has a compiled twin
        (prepared_forms.CompiledForm), else None."""
        form = self.spec.compiled
        if form is None or not self._fast:
            return None
        rows = form.geometry(self.geometry)
        return None if rows is None else (form, rows, self._tol)

    def at_series_tolerance(self, tol: float) -> PreparedModel:
        """The same model and geometry with a B-K series (a `SeriesBuilder` form) summed to relative
        tolerance `tol` instead of the engine's default 1e-15 (ln I moves by <= ~tol: 1e-6 moved it
        by <= 6.2e-7 on a vh-series fit's start grid, at ~2/3 of the cost), for ranking a fit's
        start grid; a closed form, or a geometry where the series form does not apply (the
        reference implementation at the default), is this model itself."""
        if not self._series:
            return self
        return PreparedModel(self.spec, self.geometry, tol)


def prepare(
    name: str, theta_i: ArrayLike, theta_r: ArrayLike | None = None, phi_r: ArrayLike = 180.0
) -> PreparedModel:
    """Model `name` (or alias) bound to angles in degrees (theta_r=None: co-located, theta_r =
    theta_i and phi_r = 180 deg); ValueError for an unknown model or angles out of range."""
    return PreparedModel(resolve(name), geometry(theta_i, theta_r, phi_r))
