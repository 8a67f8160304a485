"""Fit parameters: value, bounds, log space, vary, and tied expressions.

A `Parameter` is one coordinate the optimiser may move (`vary=True`) or a value held fixed
(`vary=False`). A parameter whose bounds are positive and span more than a factor of 20 is fitted
in log space (u = ln p; its 95 % interval is formed there and exponentiated, so it stays inside the
bounds); a physically positive length or slope whose lower bound is 0 gets a tiny positive lower
bound instead (1e-9 of the upper). An open upper bound of a log-space parameter is closed at
FIT_RANGE[1] so that every internal coordinate is finite.

A `Tie` is a model parameter computed from fitted ones: the ridge parametrisation of the
Beckmann-Kirchhoff sigma-T models fits (ln sigma, ln slope) and ties T = sigma / slope, so that the
very-rough regime's unidentifiable direction is one coordinate axis (sigma); the tie's value is
clipped to the model parameter's own bounds.

`ParameterSet` maps internal coordinates u (rows of a matrix: one parameter vector per row) to the
model's keyword arguments in natural units, vectorised over rows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

FIT_RANGE = (1e-6, 1e6)
LOG_SPAN = 20.0  # bounds wider than this factor (both > 0): fitted in log space
RIDGE_SLOPE_BOUNDS = (1e-4, 1e4)


@dataclass
class Parameter:
    """One parameter in natural units: value (the default or start), bounds, log space, vary."""

    name: str
    value: float
    lower: float = -math.inf
    upper: float = math.inf
    log: bool = False
    vary: bool = True
    unit: str = ""

    def to_internal(self, v: float | np.ndarray) -> float | np.ndarray:
        """Natural -> internal coordinate (ln v in log space)."""
        return np.log(v) if self.log else v

    def to_natural(self, u: np.ndarray) -> np.ndarray:
        """Internal -> natural, clipped to the bounds (the log map can round a hair outside)."""
        v = np.exp(np.clip(u, -700.0, 700.0)) if self.log else u
        return np.clip(v, self.lower, self.upper)

    def internal_bounds(self) -> tuple[float, float]:
        """Bounds of the internal coordinate."""
        if self.log:
            return math.log(self.lower), (math.log(self.upper) if math.isfinite(self.upper) else math.inf)
        return self.lower, self.upper


@dataclass(frozen=True)
class Tie:
    """A model parameter `name` = `numerator` / `denominator` (fitted parameters), kept inside
    [lower, upper]; T = sigma / slope in the ridge parametrisation."""

    name: str
    numerator: str
    denominator: str
    lower: float
    upper: float
    unit: str = ""

    def value(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """The tied parameter's value from the fitted ones (natural units), clipped to its bounds."""
        # min(max(.)) is np.clip's value (NaN kept) without its Python-level dispatch
        ratio = values[self.numerator] / values[self.denominator]
        return np.minimum(np.maximum(ratio, self.lower), self.upper)


def make_parameter(
    name: str, lower: float, upper: float, default: float, unit: str, positive: bool
) -> Parameter:
    """A free parameter from a registry ParamSpec: log space where the bounds span decades
    (module docstring); `positive`: physically > 0 even if the registry's lower bound is 0."""
    log = lower > 0 and (not math.isfinite(upper) or upper / lower > LOG_SPAN)
    if lower == 0.0 and positive:
        lower, log = (1e-9 * upper if math.isfinite(upper) else FIT_RANGE[0]), True
    if log and not math.isfinite(upper):
        upper = FIT_RANGE[1]
    return Parameter(name, max(default, lower), lower, upper, log, True, unit)


@dataclass
class ParameterSet:
    """The free parameters (in optimiser order), the held values and the ties of one fit."""

    free: list[Parameter]
    held: dict[str, float]
    ties: list[Tie] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        """Names of the free (fitted) coordinates."""
        return [p.name for p in self.free]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) arrays of the internal coordinates."""
        b = [p.internal_bounds() for p in self.free]
        return np.array([x[0] for x in b], dtype=float), np.array([x[1] for x in b], dtype=float)

    def model_kwargs(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """The model's own parameters for the rows of u (ties applied, tie inputs that are not
        model parameters dropped), natural units, one value per row."""
        if u.ndim != 2:
            u = np.atleast_2d(u)
        return self._with_ties(self._free_natural(u))

    def _free_natural(self, u: np.ndarray) -> np.ndarray:
        """The free parameters' natural values (rows of u), each clipped to its bounds."""
        log, lo, hi, all_log = self._natural_map()
        e = np.exp(np.minimum(np.maximum(u, -700.0), 700.0))  # np.clip's values, without its dispatch
        v = e if all_log else np.where(log, e, u)
        return np.minimum(np.maximum(v, lo), hi)

    def _with_ties(self, v: np.ndarray) -> dict[str, np.ndarray]:
        """{model parameter: values} from the free parameters' natural values v (rows): ties applied,
        tie inputs that are not model parameters dropped."""
        values = {p.name: v[:, j] for j, p in enumerate(self.free)}
        for t in self.ties:
            values[t.name] = t.value(values)
        for t in self.ties:
            values.pop(t.denominator, None)
        return values

    def _natural_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """(log space?, lower, upper, all in log space?) of the free parameters, computed once."""
        cached = self.__dict__.get("_map")
        if cached is None:
            cached = (
                np.array([p.log for p in self.free], dtype=bool),
                np.array([p.lower for p in self.free], dtype=float),
                np.array([p.upper for p in self.free], dtype=float),
                all(p.log for p in self.free),
            )
            self.__dict__["_map"] = cached
        return cached

    def coordinates_and_natural(self, u: Sequence[float]) -> tuple[dict[str, float], dict[str, float]]:
        """({free coordinate: its natural value}, {every parameter: its natural value}) of one
        vector, as floats, from one pass (the same values as `Parameter.to_natural` and
        `model_kwargs`)."""
        v = self._free_natural(np.asarray(u, dtype=float)[None, :])
        coords = dict(zip([p.name for p in self.free], v[0].tolist(), strict=True))
        return coords, {k: float(x[0]) for k, x in self._with_ties(v).items()}
