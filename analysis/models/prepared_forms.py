"""Closed forms split into a geometry part, computed once, and a parameter part, computed per call.

Each factory takes a `Geometry` (B-K convention, geometry.py) and returns `f(**params) -> ndarray`
evaluating the same equation as the model's reference implementation (bk_closed_forms.py,
oren_nayar.py, wolff.py), or None when the geometry holds one of the singular points that the
reference implementation treats as a limit (cos theta_i = 0, cos theta_i + cos theta_r = 0); the
caller then uses the reference implementation. Without validation, for `prepare` (prepare.py).

The product forms used here equal the log forms of bk_closed_forms.py to a few ulps wherever the
result is a normal double (tests/models/test_models_prepare.py checks both against each other):

    Eq. 3 (slight):  pi T^2 X exp(-(g + k^2 rho^2 T^2 / 4)),  g = (k sigma)^2 s^2,  s = ci + cr,
                     X = (k sigma num / ci)^2 (bk), ci g (vh), mu ci^2 g (fresnel)
    Eq. 4 (rough):   (lambda^2 / 4 pi) G_s / m^2 exp(-(rho/s)^2 / (4 m^2)),
                     G_s = num^2 / (ci^2 s^4) (bk), ci / s^2 (vh), mu ci^2 / s^2 (fresnel)
    Eq. 7 (Oren-Nayar):  A ci + B max(0, -cos phi_r) sin alpha (ci tan beta)
    Eq. 9 (Wolff):   ci T(ti, n) T(tr, n)

with mu = T(ti, n) T(tr, n) the Fresnel transmittances of fresnel.py (one when theta_r = theta_i).
Lengths in micrometres, angles in degrees (sigma_alpha), lambda in micrometres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .bk_closed_forms import ROUGH_WAVELENGTH_UM
from .bk_series import DEFAULT_TOL, exponential_series, gaussian_series, kernel_tables
from .geometry import Geometry

Form = Callable[..., np.ndarray]
_ROUGH_C = ROUGH_WAVELENGTH_UM**2 / (4.0 * np.pi)
_DEG = np.pi / 180.0


def _transmittance(c: np.ndarray, c2: np.ndarray) -> Callable[[Any], np.ndarray]:
    """1 - f(theta, n) (Eq. 10, fresnel.py's cancellation-free form) as a function of n, with
    cos theta and cos^2 theta precomputed; valid for cos theta > 0; exactly 1 at n = 1."""

    def t(n: Any) -> np.ndarray:
        ct = np.sqrt((n - 1.0) * (n + 1.0) + c2) / n
        ds = c + n * ct
        dp = n * c + ct
        t_n = np.minimum(2.0 * n * c * ct * (1.0 / (ds * ds) + 1.0 / (dp * dp)), 1.0)
        if type(n) is float:  # the common scalar case without np.where's copy
            return t_n if n != 1.0 else np.ones(t_n.shape)
        return np.where(n == 1.0, 1.0, t_n)  # no interface: exactly 1, as fresnel.py

    return t


def _mu(geo: Geometry) -> Callable[[Any], np.ndarray] | None:
    """mu(n) = T(ti, n) T(tr, n); squared once when theta_r = theta_i everywhere; None when a
    direction is grazing (the reference handles the n = 1 limit there)."""
    if not geo.no_grazing:
        return None
    ti = _transmittance(geo.ci, geo.ci * geo.ci)
    if geo.colocated or np.array_equal(geo.ci, geo.cr):

        def mu_same(n: Any) -> np.ndarray:
            t = ti(n)
            return t * t

        return mu_same
    tr = _transmittance(geo.cr, geo.cr * geo.cr)
    return lambda n: ti(n) * tr(n)


def lambert_form(geo: Geometry) -> Form | None:
    """Lambert: cos theta_i (a new array each call)."""
    ci = geo.ci
    return lambda: ci.copy()


def oren_nayar_form(geo: Geometry) -> Form | None:
    """Eq. 7 with its geometry term max(0, -cos phi_r) sin alpha ci tan beta precomputed; co-located
    (alpha = beta = theta, cos phi_r = -1) it is si si, bitwise the general expression's value."""
    if geo.colocated:
        term = geo.si * geo.si
    else:
        ti_is_beta = geo.ci >= geo.cr
        s_alpha = np.where(ti_is_beta, geo.sr, geo.si)
        c_beta = np.where(ti_is_beta, 1.0, np.where(geo.cr > 0, geo.cr, 1.0))
        ci_tan_beta = np.where(ti_is_beta, geo.si, geo.ci * geo.sr / c_beta)
        term = np.maximum(0.0, -geo.cp) * s_alpha * ci_tan_beta
    ci = geo.ci

    def f(sigma_alpha: Any) -> np.ndarray:
        s2 = (sigma_alpha * _DEG) ** 2
        return (1.0 - 0.5 * s2 / (s2 + 0.33)) * ci + (0.45 * s2 / (s2 + 0.09)) * term

    return f


def wolff_form(geo: Geometry) -> Form | None:
    """Eq. 9: ci mu(n)."""
    mu, ci = _mu(geo), geo.ci
    if mu is None:
        return None
    return lambda n: ci * mu(n)


def wolff_nayar_oren_form(geo: Geometry) -> Form | None:
    """Oren-Nayar Eq. 7 times both Fresnel factors of Eq. 9."""
    on, mu = oren_nayar_form(geo), _mu(geo)
    if on is None or mu is None:
        return None
    return lambda sigma_alpha, n: on(sigma_alpha) * mu(n)


def slight_form(factor: str) -> Callable[[Geometry], Form | None]:
    """Eq. 3 with geometrical factor `factor` ("bk", "vh", "fresnel")."""

    def build(geo: Geometry) -> Form | None:
        if not geo.regular:
            return None
        s2, rho2, ci = geo.csum**2, geo.rho**2, geo.ci
        if factor == "bk":
            x0 = (geo.beckmann_numerator / ci) ** 2

            def f_bk(sigma: Any, T: Any, wavelength: Any) -> np.ndarray:
                k2 = (2.0 * np.pi / wavelength) ** 2
                ks2 = k2 * sigma * sigma
                t2 = T * T
                return np.pi * t2 * ks2 * x0 * np.exp(-(ks2 * s2 + 0.25 * k2 * rho2 * t2))

            return f_bk
        if factor == "vh":

            def f_vh(sigma: Any, T: Any, wavelength: Any) -> np.ndarray:
                k2 = (2.0 * np.pi / wavelength) ** 2
                g = k2 * sigma * sigma * s2
                t2 = T * T
                return np.pi * t2 * ci * g * np.exp(-(g + 0.25 * k2 * rho2 * t2))

            return f_vh
        mu, ci2 = _mu(geo), ci * ci
        if mu is None:
            return None

        def f_fr(sigma: Any, T: Any, wavelength: Any, n: Any) -> np.ndarray:
            k2 = (2.0 * np.pi / wavelength) ** 2
            g = k2 * sigma * sigma * s2
            t2 = T * T
            return np.pi * t2 * mu(n) * ci2 * g * np.exp(-(g + 0.25 * k2 * rho2 * t2))

        return f_fr

    return build


def rough_form(factor: str) -> Callable[[Geometry], Form | None]:
    """Eq. 4 with geometrical factor `factor` (co-located bk: Eq. 5, vh: Eq. 6)."""

    def build(geo: Geometry) -> Form | None:
        if not geo.regular:
            return None
        s, ci = geo.csum, geo.ci
        q = -0.25 * (geo.rho / s) ** 2  # -tilt^2 / 4
        if factor in ("bk", "vh"):
            gs = _ROUGH_C * ((geo.beckmann_numerator / (ci * s * s)) ** 2 if factor == "bk" else ci / (s * s))

            def f(slope: Any) -> np.ndarray:
                inv = 1.0 / (slope * slope)
                return gs * inv * np.exp(q * inv)

            return f
        mu, c0 = _mu(geo), _ROUGH_C * (ci / s) ** 2
        if mu is None:
            return None

        def f_fr(slope: Any, n: Any) -> np.ndarray:
            inv = 1.0 / (slope * slope)
            return c0 * mu(n) * inv * np.exp(q * inv)

        return f_fr

    return build


class SeriesBuilder:
    """`series_form`'s builder: `builder(geo)` is the form at the engine's default tolerance (as
    every registry form), `builder(geo, tol)` the same form with the series summed to relative
    tolerance `tol` (bk_series: [1e-16, 1e-2]; e.g. for ranking a fit's start grid,
    `PreparedModel.at_series_tolerance`)."""

    __slots__ = ("_build",)

    def __init__(self, build: Callable[[Geometry, float], Form | None]) -> None:
        """Wrap `build(geo, tol)`."""
        self._build = build

    def __call__(self, geo: Geometry, tol: float = DEFAULT_TOL) -> Form | None:
        """The form at `geo` with the series to relative tolerance `tol` (None: singular geometry)."""
        return self._build(geo, tol)


def _series_ln_geo(factor: str, ln_c: float, geo: Geometry, s2: np.ndarray) -> np.ndarray:
    """ln c + ln G of `series_form` (its angle-only logarithms)."""
    ci = geo.ci
    if factor == "bk":
        return ln_c + 2.0 * (np.log(geo.beckmann_numerator) - np.log(ci))
    if factor == "vh":
        return ln_c + np.log(ci) + np.log(s2)
    return ln_c + 2.0 * np.log(ci) + np.log(s2)


def _series_ln_c(correlation: str) -> float:
    return float(np.log(np.pi if correlation == "gauss" else 2.0 * np.pi))


def series_form(factor: str, correlation: str) -> SeriesBuilder:
    """The full B-K series (Eq. 1, Gaussian correlation; or the exponential-correlation series of
    models.md) with geometrical factor `factor`, in the log form of bk_closed_forms._diffuse with its
    angle-only logarithms computed once:

        ln I = ln c + 2 ln T + 2 ln(k sigma) + ln G + ln(S / g),   k = 2 pi / lambda,
        G = num^2 / ci^2 (bk), ci s^2 (vh), mu ci^2 s^2 (fresnel),  c = pi (Gaussian), 2 pi (exp.)

    with S / g from the series engine (bk_series, at its default tolerance unless the builder is
    given one: `SeriesBuilder`) at g = (k sigma s)^2, q = k rho T; sigma = 0 or T = 0 give
    ln 0 = -inf, I = 0 (the reference's limits)."""
    engine = gaussian_series if correlation == "gauss" else exponential_series
    ln_c = _series_ln_c(correlation)

    def build(geo: Geometry, tol: float = DEFAULT_TOL) -> Form | None:
        if not geo.regular:
            return None
        s2, rho = geo.csum**2, geo.rho
        mu = _mu(geo) if factor == "fresnel" else None
        if factor == "fresnel" and mu is None:
            return None
        ln_geo = _series_ln_geo(factor, ln_c, geo, s2)

        def f(sigma: Any, T: Any, wavelength: Any, n: Any = None) -> np.ndarray:
            k = 2.0 * np.pi / wavelength
            ks = k * sigma
            g = ks * ks * s2
            ln_s_over_g = engine(g, k * T * rho, tol, over_g=True).log_value
            with np.errstate(divide="ignore", over="ignore"):
                ln_i = ln_geo + 2.0 * (np.log(T) + np.log(ks))
                if type(ln_i) is np.ndarray and ln_i.shape == ln_s_over_g.shape:  # in place: the same values
                    ln_i += ln_s_over_g
                else:
                    ln_i = ln_i + ln_s_over_g
                if mu is not None:
                    ln_i = ln_i + np.log(mu(n))
                return np.exp(ln_i, out=ln_i) if type(ln_i) is np.ndarray else np.exp(ln_i)

        return f

    return SeriesBuilder(build)


@dataclass(frozen=True)
class CompiledForm:
    """A model's form as a function the fitter compiles with its solver (analysis/fitting/compiled.py;
    a registry entry's `compiled`, None for the models without one).

    `function` in module `module` (imported only when the solver is built: it may import numba)
    computes the values of every parameter vector of P (m, k) in the registry's parameter order,
    natural units, into out (n, m), with the signature of analysis/models/compiled_series.py;
    `geometry(geo)` gives its geometry rows (rows, n) at a prepared geometry (None: the form does
    not apply there, the fitter's Python path is used); `tables(tol)` the arrays it reads besides
    (three 2-d float arrays); `sources`: the other modules compiled into the solver with it (their
    source is part of the compiled module's name with `module`'s, so a change rebuilds it)."""

    module: str
    function: str
    geometry: Callable[[Geometry], np.ndarray | None] = field(repr=False)
    tables: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]] = field(repr=False)
    sources: tuple[str, ...] = ()


def series_compiled(factor: str, correlation: str) -> CompiledForm | None:
    """`series_form(factor, correlation)` as a compiled form (analysis/models/compiled_series.py):
    geometry rows (ln c + ln G, s^2, rho), the same logarithms as series_form; None for the Fresnel
    factor (its mu(n) has no compiled form: the fitter's Python path)."""
    if factor not in ("bk", "vh"):
        return None
    ln_c = _series_ln_c(correlation)

    def rows(geo: Geometry) -> np.ndarray | None:
        if not geo.regular:
            return None
        s2 = geo.csum**2
        ln_geo = _series_ln_geo(factor, ln_c, geo, s2)
        shape = np.broadcast_shapes(np.shape(ln_geo), np.shape(s2), np.shape(geo.rho))
        return np.ascontiguousarray(
            np.stack([np.broadcast_to(x, shape).ravel() for x in (ln_geo, s2, geo.rho)]), dtype=float
        )

    return CompiledForm(
        "analysis.models.compiled_series",
        "gauss_values" if correlation == "gauss" else "exp_values",
        rows,
        kernel_tables,
        ("analysis.models.bk_series_kernel", "analysis.models.vexp"),
    )
