"""The model registry: every model with its parameters, units, bounds and error bound, and
``evaluate``/``check_params``, the single entry point the renderer, the fitter and the CLI use.

Radiance is returned with A = rho = E0 = 1 and without the specular spike I0 (fits add a free
scale). Angles are in degrees and lengths in micrometres; sigma_alpha is in degrees.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from . import bk_closed_forms as bk
from . import combined
from . import prepared_forms as pf
from .bk_series import DEFAULT_TOL
from .geometry import Geometry, geometry, is_colocated
from .oren_nayar import lambert, oren_nayar
from .two_image import slope_estimate
from .wolff import wolff, wolff_nayar_oren


@dataclass(frozen=True)
class ParamSpec:
    """One model parameter: valid closed interval [lower, upper] and the default used when omitted."""

    name: str
    unit: str
    lower: float
    upper: float
    default: float
    description: str
    starts: tuple[float, ...] = ()  # candidate start values for a fit (besides the default)
    positive: bool = False  # physically > 0 (a fit keeps it off a lower bound of 0, in log space)


@dataclass(frozen=True)
class Validity:
    """Where a model holds, as a predicate on parameters and geometry.

    `check(params, cos_i, cos_r)` returns None where the model is valid, else the warning (one
    line); cos_i, cos_r are the cosines of the measurements the data are informative at. `needs`:
    the parameters the predicate reads; when the model's own fit lacks them the fitter takes them
    from the best fit of a model valid everywhere (`ModelKnowledge.universal`), and says
    `unchecked` when there is none."""

    needs: tuple[str, ...]
    check: Callable[[Mapping[str, float], np.ndarray, np.ndarray], str | None] = field(repr=False)
    unchecked: str = ""


@dataclass(frozen=True)
class ModelKnowledge:
    """What the fitter, the report and the maps know about a model, beyond its equation.

    guess(theta_i, theta_r, phi_r, y): extra start candidates {param: values} from the data (e.g.
    the two-image slope estimate, co-located only); validity: where the model holds (regime
    warnings); universal: valid for every roughness (its fit judges the others' regimes);
    ridge: (sigma, T, slope) names of a sigma-T model fitted as (ln sigma, ln slope) with T = sigma /
    slope tied; identifiable: the combinations reported when sigma is not identifiable ("slope":
    sigma / T, "T_eff": sqrt(T^2 - 4 sigma^2) of Eq. 3 co-located); map_solver: the per-pixel solver
    of analysis.maps ("vh" or "fresnel-bk") or None; fit_warnings(params): the model's own warnings
    about a fit from its fitted parameters ({name: FitParam}), e.g. the combined models'
    identifiability (combined.identifiability_warnings)."""

    guess: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], dict[str, tuple[float, ...]]] | None = (
        field(default=None, repr=False)
    )
    validity: Validity | None = None
    universal: bool = False
    ridge: tuple[str, str, str] | None = None
    identifiable: tuple[str, ...] = ()
    map_solver: str | None = None
    fit_warnings: Callable[[Mapping[str, Any]], list[str]] | None = field(default=None, repr=False)


@dataclass(frozen=True)
class ModelSpec:
    """A registered model. ``error_bound`` is the documented relative numerical error of the
    implementation for results that are normal doubles, away from 90 deg; within 0.1 deg of 90 deg
    it is ``error_bound_grazing``. Both are checked against a 30-digit mpmath evaluation of the
    equations in tests/models. The B-K forms are exp(-E) with E up to ~700, so their bound carries
    the unavoidable ~E * 2.2e-16 that comes from rounding E itself. Measured maxima: Lambert,
    Oren-Nayar and Wolff below 1e-15; B-K slight/rough 3.3e-13; series 3e-13 (the sum itself
    is good to 3e-14 at the default tol 1e-15).

    ``form(geo)`` returns the model bound to `geo` (prepared_forms.py), a callable that returns a new
    float array on every call, or None where it does not apply. ``form_normal_off_grazing``: its
    values are finite normal doubles, and computing them raises no floating-point warning, wherever
    cos theta_i > 0 and cos theta_r > 0, for parameters inside their bounds (the diffuse models: no
    exponential to underflow), so `evaluate` checks the geometry once (remembered with it) instead
    of every result; tests/models/test_evaluate_memo.py checks the claim. ``compiled``: the same
    form as a function the fitter compiles with its solver (prepared_forms.CompiledForm), or None:
    the fitter's Python path."""

    name: str
    description: str
    equation: str
    params: tuple[ParamSpec, ...]
    func: Callable[..., np.ndarray] = field(repr=False)
    aliases: tuple[str, ...] = ()
    error_bound: float = 5e-13
    error_bound_grazing: float = 1e-12
    form: Callable[[Geometry], Callable[..., np.ndarray] | None] | None = field(default=None, repr=False)
    knowledge: ModelKnowledge = field(default_factory=lambda: ModelKnowledge())
    form_normal_off_grazing: bool = False
    compiled: pf.CompiledForm | None = field(default=None, repr=False)

    @cached_property
    def param_names(self) -> tuple[str, ...]:
        """Parameter names in their canonical order."""
        return tuple(p.name for p in self.params)

    @cached_property
    def param_set(self) -> frozenset[str]:
        """Parameter names as a set (for checking keyword arguments)."""
        return frozenset(self.param_names)

    def defaults(self) -> dict[str, float]:
        """Default value of every parameter."""
        return {p.name: p.default for p in self.params}

    def param(self, name: str) -> ParamSpec:
        """The ParamSpec called ``name`` (ValueError naming the model if unknown)."""
        for p in self.params:
            if p.name == name:
                return p
        raise ValueError(_unknown_param_message(self, name))


SIGMA = ParamSpec("sigma", "um", 0.0, 1.0e4, 0.1, "RMS surface height sigma", (0.02, 0.1, 0.5, 2.0, 10.0),
                  positive=True)
T_CORR = ParamSpec("T", "um", 0.0, 1.0e5, 1.0, "surface correlation length T", (0.1, 0.5, 2.0, 10.0, 50.0),
                   positive=True)
WAVELENGTH = ParamSpec("wavelength", "um", 0.1, 20.0, 0.55, "wavelength lambda of the light")
# n starts evenly spread in ln(n - 1) over 1.05..3: chi^2(n) can have several basins
N_INDEX = ParamSpec("n", "", 1.0, 10.0, 1.5, "refractive index n of the dielectric (1 = no interface)",
                    tuple(float(1.0 + x) for x in np.geomspace(0.05, 2.0, 9)))
# slope starts a factor sqrt(2) apart over 0.02..8: with n free, a start grid a factor 3 apart in
# slope left every start outside the true basin (tests/analysis/test_fit_basins.py)
SLOPE_STARTS = tuple(float(x) for x in np.geomspace(0.02, 8.0, 18))
SLOPE = ParamSpec("slope", "", 1.0e-6, 1.0e6, 0.3, "RMS slope m = sigma / T", SLOPE_STARTS, positive=True)
SIGMA_ALPHA = ParamSpec("sigma_alpha", "deg", 0.0, 90.0, 20.0, "Oren-Nayar facet-slope deviation sigma_alpha",
                        (5.0, 15.0, 30.0, 50.0, 75.0))

DIFFUSE_FRACTION = ParamSpec("diffuse_fraction", "", 0.0, 1.0, 0.5,
                             "diffuse share of the radiance with light and camera on the normal",
                             (0.1, 0.3, 0.7, 0.9))
LOBE_SLOPE = ParamSpec("slope", "", 1.0e-3, 10.0, 0.3, "RMS slope m of the B-K lobe (no lobe beyond ~3)",
                       (0.1, 0.3, 1.0, 3.0), positive=True)

SLIGHT_G_MAX = 0.4  # Eq. 3 is the series' first term: relative truncation error about g / 4
ROUGH_G_MIN = 10.0  # Eqs. 4-6, 13 differ from the series by O(1/g)


def roughness_g(params: Mapping[str, float], cos_i: np.ndarray, cos_r: np.ndarray) -> np.ndarray:
    """g = (2 pi sigma / lambda)^2 (cos ti + cos tr)^2 (Eq. 1) at each measurement."""
    return (2.0 * np.pi * params["sigma"] / params["wavelength"]) ** 2 * (cos_i + cos_r) ** 2


def _slight_check(params: Mapping[str, float], cos_i: np.ndarray, cos_r: np.ndarray) -> str | None:
    g = roughness_g(params, cos_i, cos_r)
    if g.size and float(g.max()) > SLIGHT_G_MAX:
        return (f"slightly-rough form (Eq. 3) used at g up to {float(g.max()):.3g}; it needs g << 1 "
                "(its truncation error is about g/4)")
    return None


def _rough_check(params: Mapping[str, float], cos_i: np.ndarray, cos_r: np.ndarray) -> str | None:
    g = roughness_g(params, cos_i, cos_r)
    if g.size and float(g.min()) < ROUGH_G_MIN:
        return (f"very-rough closed form used where g drops to {float(g.min()):.3g} over the informative "
                "angles (the closed form needs g >> 1)")
    return None


SLIGHT_VALIDITY = Validity(("sigma", "wavelength"), _slight_check)
ROUGH_VALIDITY = Validity(
    ("sigma", "wavelength"),
    _rough_check,
    "very-rough closed form: its regime (g >> 1) is not checked, and at finite g it differs from the full "
    "series by O(1/g); fit a series model (e.g. vh-series) to check",
)


def _slope_guess(theta_i: np.ndarray, theta_r: np.ndarray, phi_r: np.ndarray,
                 y: np.ndarray) -> dict[str, tuple[float, ...]]:
    """Two-image slope estimate (co-located V-H Eq. 6) as start candidates; only co-located."""
    if not is_colocated(theta_i, theta_r, phi_r):
        return {}
    m = slope_estimate(theta_i, y)
    return {} if m is None else {"slope": (m, 0.6 * m, 1.6 * m)}

RIDGE = ("sigma", "T", "slope")
SERIES_ERROR_BOUND = 1e-12  # default tol 1e-15 plus rounding of the log-sum (tests/models)

_FACTOR_TEXT = {
    "bk": ("Beckmann F^2", "Eq. 2"),
    "vh": ("Vernold-Harvey cos ti", "V-H"),
    "fresnel": ("Fresnel mu", "Eq. 13"),
}


def _specs() -> dict[str, ModelSpec]:
    specs: list[ModelSpec] = [
        ModelSpec("lambert", "Lambertian diffuse reflector, cos theta_i", "Lambert", (), lambert,
                  error_bound=2e-15, error_bound_grazing=2e-15, form=pf.lambert_form,
                  form_normal_off_grazing=True),
        ModelSpec(
            "oren-nayar",
            "Oren-Nayar rough diffuse model without interreflections (units rho E0/pi)",
            "Eq. 7 (co-located Eq. 8)",
            (SIGMA_ALPHA,),
            lambda geo, sigma_alpha: oren_nayar(geo, sigma_alpha),
            error_bound=2e-15,
            error_bound_grazing=2e-15,
            form=pf.oren_nayar_form,
            form_normal_off_grazing=True,
        ),
        ModelSpec(
            "wolff",
            "Wolff smooth-dielectric diffuse model with Fresnel attenuation in and out",
            "Eqs. 9-11 (co-located Eq. 12)",
            (N_INDEX,),
            lambda geo, n: wolff(geo, n),
            error_bound=2e-15,
            error_bound_grazing=2e-15,
            form=pf.wolff_form,
            form_normal_off_grazing=True,
        ),
        ModelSpec(
            "wolff-nayar-oren",
            "product form: Oren-Nayar Eq. 7 times both Fresnel factors of Eq. 9",
            "models.md, Wolff-Nayar-Oren (product form)",
            (SIGMA_ALPHA, N_INDEX),
            lambda geo, sigma_alpha, n: wolff_nayar_oren(geo, sigma_alpha, n),
            error_bound=2e-15,
            error_bound_grazing=2e-15,
            form=pf.wolff_nayar_oren_form,
            form_normal_off_grazing=True,
        ),
    ]
    combined_knowledge = ModelKnowledge(guess=_slope_guess, fit_warnings=combined.identifiability_warnings)
    specs += [  # diffuse + B-K lobe for near-Lambertian real samples (combined.py)
        ModelSpec("lambert+vh-rough", "Lambert plus a very-rough V-H lobe, d cos ti + (1 - d) L/L0",
                  "combined.py (Lambert + Eq. 4 with V-H)", (DIFFUSE_FRACTION, LOBE_SLOPE),
                  combined.lambert_lobe, form=combined.lambert_lobe_form,
                  knowledge=combined_knowledge),
        ModelSpec("oren-nayar+vh-rough", "Oren-Nayar plus a very-rough V-H lobe, d ON/A + (1 - d) L/L0",
                  "combined.py (Eq. 7 + Eq. 4 with V-H)", (SIGMA_ALPHA, DIFFUSE_FRACTION, LOBE_SLOPE),
                  combined.oren_nayar_lobe, form=combined.oren_nayar_lobe_form,
                  knowledge=combined_knowledge),
    ]
    series_knowledge = ModelKnowledge(guess=_slope_guess, universal=True, ridge=RIDGE,
                                      identifiable=("slope", "T_eff"))
    for factor, (ftext, feq) in _FACTOR_TEXT.items():
        extra = (N_INDEX,) if factor == "fresnel" else ()
        lengths = (SIGMA, T_CORR, WAVELENGTH) + extra

        def mk_series(f: str, form: str) -> Callable[..., np.ndarray]:
            fn = bk.series if form == "gauss" else bk.series_exp

            def run(geo: Geometry, sigma: Any, T: Any, wavelength: Any, n: Any = None) -> np.ndarray:
                return fn(geo, f, sigma, T, wavelength, n, DEFAULT_TOL)  # type: ignore[arg-type]

            return run

        def mk_slight(f: str) -> Callable[..., np.ndarray]:
            def run(geo: Geometry, sigma: Any, T: Any, wavelength: Any, n: Any = None) -> np.ndarray:
                return bk.slight(geo, f, sigma, T, wavelength, n)  # type: ignore[arg-type]

            return run

        def mk_rough(f: str) -> Callable[..., np.ndarray]:
            def run(geo: Geometry, slope: Any, n: Any = None) -> np.ndarray:
                return bk.rough(geo, f, slope, n)  # type: ignore[arg-type]

            return run

        rough_eq = {"bk": "Eq. 4 (co-located Eq. 5)", "vh": "Eq. 4 with V-H (co-located Eq. 6)",
                    "fresnel": "Eq. 4 with mu of Eq. 13"}[factor]
        specs += [
            ModelSpec(
                f"{factor}-series",
                f"B-K diffuse series, Gaussian correlation, {ftext}; valid for every roughness",
                f"Eq. 1 (diffuse part) with {feq}",
                lengths,
                mk_series(factor, "gauss"),
                error_bound=SERIES_ERROR_BOUND,
                error_bound_grazing=SERIES_ERROR_BOUND * 10,
                form=pf.series_form(factor, "gauss"),
                knowledge=series_knowledge,
                compiled=pf.series_compiled(factor, "gauss"),
            ),
            ModelSpec(
                f"{factor}-series-exp",
                f"B-K diffuse series, exponential correlation, {ftext}",
                f"models.md exponential-correlation series with {feq}",
                lengths,
                mk_series(factor, "exp"),
                error_bound=SERIES_ERROR_BOUND,
                error_bound_grazing=SERIES_ERROR_BOUND * 10,
                form=pf.series_form(factor, "exp"),
                knowledge=series_knowledge,
                compiled=pf.series_compiled(factor, "exp"),
            ),
            ModelSpec(
                f"{factor}-slight",
                f"B-K slightly rough (g << 1), first term of the series, {ftext}",
                f"Eq. 3 with {feq}",
                lengths,
                mk_slight(factor),
                form=pf.slight_form(factor),
                knowledge=ModelKnowledge(guess=_slope_guess, validity=SLIGHT_VALIDITY, ridge=RIDGE,
                                         identifiable=("slope", "T_eff")),
            ),
            ModelSpec(
                f"{factor}-rough",
                f"B-K very rough (g >> 1), {ftext}; constant lambda^2/(4 pi) with lambda = "
                f"{bk.ROUGH_WAVELENGTH_UM} um",
                f"{rough_eq}" if factor != "fresnel" else "Eq. 4 with mu of Eq. 13 (the paper's proposal)",
                (SLOPE,) + extra,
                mk_rough(factor),
                aliases=("corrected-bk",) if factor == "fresnel" else (),
                form=pf.rough_form(factor),
                knowledge=ModelKnowledge(guess=_slope_guess, validity=ROUGH_VALIDITY,
                                         map_solver={"vh": "vh", "fresnel": "fresnel-bk"}.get(factor)),
            ),
        ]
    return {s.name: s for s in specs}


REGISTRY: dict[str, ModelSpec] = _specs()
ALIASES: dict[str, str] = {alias: s.name for s in REGISTRY.values() for alias in s.aliases}


def resolve(name: str) -> ModelSpec:
    """The ModelSpec of a model name or alias; ValueError with "did you mean" if unknown."""
    if name in REGISTRY:
        return REGISTRY[name]
    if name in ALIASES:
        return REGISTRY[ALIASES[name]]
    known = sorted(REGISTRY) + sorted(ALIASES)
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(f"unknown model {name!r}{hint}; known models: {', '.join(known)}")


def _unknown_param_message(spec: ModelSpec, key: str) -> str:
    close = difflib.get_close_matches(key, spec.param_names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    names = ", ".join(spec.param_names) or "none"
    return f"model {spec.name!r} has no parameter {key!r}{hint}; parameters: {names}"


def _check_value(spec: ModelSpec, p: ParamSpec, value: Any) -> np.ndarray | float:
    """`value` checked against p's bounds: a Python float in bounds as is (the common scalar case,
    NaN excluded; Python arithmetic on it is cheaper than on a 0-d array), else a float array;
    ValueError naming the model, the parameter and its bounds."""
    if type(value) is float and p.lower <= value <= p.upper:
        return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        msg = f"model {spec.name!r}: parameter {p.name} must be a number (got {value!r})"
        raise ValueError(msg) from None
    bad = ~np.isfinite(arr) | (arr < p.lower) | (arr > p.upper)
    if np.any(bad):
        got = float(arr[bad].flat[0]) if arr.ndim else float(arr)
        raise ValueError(
            f"model {spec.name!r}: parameter {p.name} must be in [{p.lower:g}, {p.upper:g}]"
            f"{' ' + p.unit if p.unit else ''} (got {got!r})"
        )
    return arr


def check_params(name: str, params: Mapping[str, Any]) -> None:
    """Raise ValueError if the model is unknown, a parameter is unknown, or a value (scalar or
    array) is outside its valid range; the message names the model, the parameter and the range.
    Omitted parameters take their defaults."""
    spec = resolve(name)
    for key, value in params.items():
        _check_value(spec, spec.param(key), value)


_TINY = float(np.finfo(float).tiny)  # the smallest normal double
_INF = float(np.inf)
_TINY_0D = np.array(_TINY)  # a 0-d array compares without converting a Python float
_F64 = np.dtype(np.float64)
Bound = tuple[Geometry, Callable[..., np.ndarray] | None]
_BOUND_CACHE: dict[tuple[Any, ...], Bound] = {}
_BOUND_CACHE_SIZE = 64
_BOUND_CACHE_MAX_POINTS = 4096  # larger geometries are not remembered (memory: 64 x a frame's angles)


def _checked_params(spec: ModelSpec, params: Mapping[str, Any]) -> tuple[dict[str, Any], bool]:
    """Every parameter of `spec` (given or default) checked against its bounds (`_check_value`), and
    whether all are scalars; unknown keys first (ValueError naming the model and the known ones)."""
    if params and not params.keys() <= spec.param_set:
        for key in params:
            spec.param(key)  # ValueError naming the model, the parameter and the known ones
    arrays: dict[str, Any] = {}
    scalars = True
    for p in spec.params:
        value = params.get(p.name, p.default)
        if not (type(value) is float and p.lower <= value <= p.upper):  # the common case: as is
            value = _check_value(spec, p, value)
            scalars = scalars and value.ndim == 0  # type: ignore[union-attr]
        arrays[p.name] = value
    return arrays, scalars


def _angles(spec: ModelSpec, theta_i: Any, theta_r: Any,
            phi_r: Any) -> tuple[np.ndarray, np.ndarray | None, Any, tuple[Any, ...] | None]:
    """The angles as float arrays (phi_r as given when a Python float) and their memo key: the model,
    the angles' float64 bytes and shapes (a float azimuth by value: equal azimuths, 0 and -0
    included, give bitwise equal cosines and sines); None for geometries of more than
    `_BOUND_CACHE_MAX_POINTS` angles."""
    ti = np.asarray(theta_i, dtype=float)
    big = _BOUND_CACHE_MAX_POINTS
    if theta_r is None and type(phi_r) is float:  # co-located, the common case
        key = None if ti.size > big else (spec.name, spec.form, ti.shape, ti.tobytes(), None, phi_r)
        return ti, None, phi_r, key
    tr = None if theta_r is None else np.asarray(theta_r, dtype=float)
    phi = phi_r if type(phi_r) is float else np.asarray(phi_r, dtype=float)
    if ti.size > big or (tr is not None and tr.size > big) or (type(phi) is not float and phi.size > big):
        return ti, tr, phi, None
    key = (spec.name, spec.form, ti.shape, ti.tobytes(), None if tr is None else (tr.shape, tr.tobytes()),
           phi if type(phi) is float else (phi.shape, phi.tobytes()))
    return ti, tr, phi, key


def _remember(key: tuple[Any, ...] | None, bound: Bound) -> None:
    """Keep `bound` for the last `_BOUND_CACHE_SIZE` keys, if it is small enough."""
    if key is None or math.prod(bound[0].shape) > _BOUND_CACHE_MAX_POINTS:
        return
    while len(_BOUND_CACHE) >= _BOUND_CACHE_SIZE:
        _BOUND_CACHE.pop(next(iter(_BOUND_CACHE), None), None)
    _BOUND_CACHE[key] = bound


@np.errstate(all="ignore")  # a geometry term's log(0) or an overflow is caught by the result check
def _form_at(
    spec: ModelSpec, geo: Geometry, arrays: Mapping[str, Any]
) -> tuple[Callable[..., np.ndarray] | None, np.ndarray | None]:
    """The model's prepared form at `geo` and its result for `arrays` (None without a form)."""
    form = spec.form(geo) if spec.form is not None else None
    return form, (None if form is None else form(**arrays))


@np.errstate(all="ignore")
def _call(form: Callable[..., np.ndarray], arrays: Mapping[str, Any]) -> np.ndarray:
    """`form(**arrays)` with floating-point warnings off (its result is checked)."""
    return form(**arrays)


def evaluate(name: str, theta_i: Any, theta_r: Any = None, phi_r: Any = 180.0, **params: Any) -> np.ndarray:
    """Radiance of model ``name`` (A = rho = E0 = 1, no specular spike) at angles in degrees.

    theta_i, theta_r in [0, 90] deg, phi_r in B-K convention (180 = back-scatter); theta_r=None is
    the co-located rig (theta_r = theta_i, phi_r = 180). Angles and parameters broadcast against
    each other; the result has the broadcast shape. Omitted parameters take their defaults.
    Validates its input, then evaluates the model's prepared form (prepared_forms.py, the equation
    split into geometry and parameter parts, checked against the reference implementation and
    against mpmath in tests/models); where the form does not apply (a singular geometry) or any
    result is not a finite normal double (underflow, a limit), those results come from the
    reference implementation, whose error bound is the documented one (so every element equals a
    scalar call at its own angles and parameters).

    The checked geometry and the form bound to it are remembered for the last `_BOUND_CACHE_SIZE`
    (model, angles) pairs of at most `_BOUND_CACHE_MAX_POINTS` angles each: a user evaluating one
    geometry many times pays the angle check, the trigonometry and the form's geometry part once.
    Keys are the angles' float64 bytes, so equal angles hit and any other value (including a bad
    one) is checked afresh. Parameters are checked on every call.
    """
    spec = REGISTRY.get(name) if type(name) is str else None
    if spec is None:
        spec = resolve(name)
    arrays, scalars = _checked_params(spec, params)
    ti, tr, phi, key = _angles(spec, theta_i, theta_r, phi_r)
    hit = None if key is None else _BOUND_CACHE.get(key)
    geo = geometry(ti, tr, phi) if hit is None else hit[0]
    shape = geo.shape if scalars else _broadcast_shape(spec, geo.shape, arrays)
    # a diffuse model off grazing: finite normal values and no floating-point warnings (ModelSpec)
    safe = spec.form_normal_off_grazing and geo.no_grazing
    if hit is None:
        if safe:
            form = spec.form(geo)  # type: ignore[misc]
            out = None if form is None else form(**arrays)
        else:
            form, out = _form_at(spec, geo, arrays)
        _remember(key, (geo, form))
    else:
        form = hit[1]
        out = None if form is None else (form(**arrays) if safe else _call(form, arrays))
    if out is not None and (safe or _all_normal(out)):
        return _shaped(out, shape)
    return _shaped(_by_element(spec, geo, arrays, shape), shape)


def _all_normal(out: Any) -> bool:
    """Every element a finite normal double >= the smallest normal (True when empty), in two
    passes: the count of elements >= the smallest normal (NaN fails the comparison) and the sum of
    squares (inf or NaN make it inf or NaN; a false alarm above 1e154 only sends the call to the
    reference implementation)."""
    if type(out) is not np.ndarray:
        out = np.asarray(out)
    return bool(np.count_nonzero(out >= _TINY_0D) == out.size and np.vdot(out, out) < _INF)


def _broadcast_shape(spec: ModelSpec, shape: tuple[int, ...], arrays: Mapping[str, Any]) -> tuple[int, ...]:
    """The shape of the angles broadcast with the parameters'; ValueError naming them if they do not."""
    shapes = {k: np.shape(a) for k, a in arrays.items()}
    try:
        return np.broadcast_shapes(shape, *shapes.values())
    except ValueError:
        got = ", ".join(f"{k} {v}" for k, v in shapes.items() if v)
        raise ValueError(f"model {spec.name!r}: parameter shapes ({got}) do not broadcast with the "
                         f"angles' shape {shape}") from None


def _shaped(out: Any, shape: tuple[int, ...]) -> np.ndarray:
    """`out` (a form's result, new on every call) as a float array of the broadcast `shape`: itself
    when it is one, else a new array."""
    if type(out) is np.ndarray and out.dtype is _F64 and out.shape == shape:
        return out
    if np.shape(out) == shape:
        return np.array(out, dtype=float)
    return np.array(np.broadcast_to(out, shape), dtype=float)


def _by_element(
    spec: ModelSpec, geo: Geometry, arrays: Mapping[str, Any], shape: tuple[int, ...]
) -> np.ndarray:
    """Each element as `evaluate` has it in a call of its own: the prepared form where its geometry
    is regular (cos theta_i, cos theta_r > 0) and its result a finite normal double, else the
    reference implementation."""
    out = np.array(np.broadcast_to(spec.func(geo, **arrays), shape), dtype=float)
    if spec.form is None:
        return out
    g = [np.broadcast_to(x, shape) for x in (geo.ci, geo.si, geo.cr, geo.sr, geo.cp, geo.sp)]
    ok = (g[0] > 0.0) & (g[2] > 0.0)
    if not ok.any():
        return out
    with np.errstate(all="ignore"):
        form = spec.form(Geometry(*(x[ok] for x in g)))
        if form is None:
            return out
        fo = np.broadcast_to(form(**{k: np.broadcast_to(v, shape)[ok] for k, v in arrays.items()}),
                             (int(ok.sum()),))
    out[ok] = np.where((fo >= _TINY) & (fo < np.inf), fo, out[ok])
    return out


def register(spec: ModelSpec) -> ModelSpec:
    """Add a model to the registry (its name and aliases must be new): from then on `evaluate`,
    `prepare`, the fitter (start values, validity, identifiable combinations from its
    `knowledge`), the report and the configs know it. Returns the spec."""
    taken = [n for n in (spec.name, *spec.aliases) if n in REGISTRY or n in ALIASES]
    if taken:
        raise ValueError(f"register: model name(s) already taken: {', '.join(taken)}")
    REGISTRY[spec.name] = spec
    ALIASES.update({alias: spec.name for alias in spec.aliases})
    return spec


def unregister(name: str) -> None:
    """Remove a registered model and its aliases (KeyError if unknown)."""
    spec = REGISTRY.pop(name)
    for alias in spec.aliases:
        ALIASES.pop(alias, None)
