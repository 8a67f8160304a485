"""The compiled two-coordinate solver: problem._levenberg_marquardt_2 with the model's compiled form
(a registry entry's `compiled`, prepared_forms.CompiledForm) in one function, so that each of a
fit's three Levenberg-Marquardt runs (profile, explore, refine) is one call into compiled code
instead of one Python model call and stencil per iteration; and the start grid's chi^2 (`costs`,
Problem.grid_costs) in the same module.

The function (compiled_lm.py) is built once per installation and compiled form with numba's
ahead-of-time compiler into an extension module in numba's cache folder by analysis/aot.py (as the
series kernel is; the shared naming, lock and failure marker), for the host's CPU: named by a hash
of compiled_lm.py, problem.py's constants, the form's module and sources (the series kernel's), the
signatures, numba's installation, the interpreter and the CPU. The build takes 42-63 s of CPU (the
series kernel, with its grouped-call paths, is compiled into it again; exp and gauss forms, two
builds side by side on a quiet 2-core machine, 2026-12-17 after GH8's Gauss-Hermite class pass;
24-36 s before SERIES7's kernel), once per installation and compiled form, up
front in the install step (``python -m analysis.prebuild``, problem.compiled_targets); a process
loads it in ~2 ms (hash ~0.7 ms, load ~1 ms) without importing numba. Where it cannot be built (no C
compiler, read-only folder, an earlier failure's marker) the fitter keeps its Python path (a warning
says so, once per form).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from analysis import aot
from analysis.fitting.parameters import ParameterSet
from analysis.models.prepared_forms import CompiledForm

PREFIX = "fit_lm2_aot_"
# compiled_lm.lm2's arguments, in the order `lm2_compiled` (problem.py) passes them
SIGNATURE = (
    "i8(f8[:, ::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, :, ::1], b1[::1], "
    "b1[::1], i8[::1], b1, b1[::1], b1, b1, b1, f8, i8, "
    "f8[::1], f8[::1], f8[::1], f8[::1], i8[::1], i8[::1], i8[::1], f8[::1], f8[::1], b1[::1], f8[::1], "
    "f8[::1], "
    "f8[:, ::1], f8, f8[:, ::1], f8[:, ::1], f8[:, ::1])"
)
# compiled_lm's start-grid costs: (U, out, y, w, the parameter map, geometry rows, tolerance, tables)
COSTS_SIGNATURE = (
    "i8(f8[:, ::1], f8[::1], f8[::1], f8[::1], i8[::1], i8[::1], i8[::1], f8[::1], f8[::1], b1[::1], "
    "f8[::1], f8[::1], f8[:, ::1], f8, f8[:, ::1], f8[:, ::1], f8[:, ::1])"
)
_HERE = Path(__file__).resolve().parent
Constants = tuple[float, int, float, float]
_SOLVERS: dict[tuple[str, str, Constants], Any] = {}


def module_path(form: CompiledForm, constants: Constants) -> Path:
    """The compiled solver's file for `form` and problem.py's `constants` (module docstring)."""
    sources = (_HERE / "compiled_lm.py", *(aot.source_file(m) for m in (form.module, *form.sources)))
    parts = (repr(constants), form.module, form.function, SIGNATURE, COSTS_SIGNATURE)
    return aot.module_path(PREFIX, sources, parts)


def target(form: CompiledForm, constants: Constants) -> aot.Target:
    """The solver's module with `form` for analysis/aot.py (its build and the install step)."""

    def configure(cc: Any) -> None:
        import importlib

        from analysis.fitting import compiled_lm

        values = getattr(importlib.import_module(form.module), form.function)
        cc.export("lm2", SIGNATURE)(compiled_lm.make_lm2(values, constants))
        cc.export("costs", COSTS_SIGNATURE)(compiled_lm.make_costs(values, constants[0]))

    return aot.Target(f"fit solver {form.module.rsplit('.', 1)[-1]}.{form.function}",
                      module_path(form, constants), configure)


def solver(form: CompiledForm, constants: Constants) -> Any:
    """The compiled module for `form` and problem.py's (BAD_COST, EXTRA_ITERATIONS, H_REL, H2_REL),
    with `lm2` and `costs` (compiled_lm), built first if there is none; None where it cannot be
    built (the fitter's Python path), remembered per process."""
    key = (form.module, form.function, constants)
    if key not in _SOLVERS:
        _SOLVERS[key] = aot.obtain(lambda: target(form, constants), "fit: compiled solver", "the Python path")
    return _SOLVERS[key]


def parameter_map(
    ps: ParameterSet, names: tuple[str, ...], defaults: dict[str, float]
) -> tuple[np.ndarray, ...] | None:
    """ParameterSet.model_kwargs as arrays for compiled_lm (its module docstring): (kind, ia, ib, c0,
    c1) per model parameter in the registry's order, (log?, lower, upper) per free coordinate; None
    where a tie reads a parameter that is not free (not expressible: the Python path)."""
    free = [p.name for p in ps.free]
    ties = {t.name: t for t in ps.ties}
    kind, ia, ib, c0, c1 = [], [], [], [], []
    for name in names:
        if name in ties:
            t = ties[name]
            if t.numerator not in free or t.denominator not in free:
                return None
            kind.append(2)
            ia.append(free.index(t.numerator))
            ib.append(free.index(t.denominator))
            c0.append(t.lower)
            c1.append(t.upper)
        elif name in free and not any(t.denominator == name for t in ps.ties):
            kind.append(0)
            ia.append(free.index(name))
            ib.append(0)
            c0.append(0.0)
            c1.append(0.0)
        else:
            kind.append(1)
            ia.append(0)
            ib.append(0)
            c0.append(float(ps.held.get(name, defaults[name])))
            c1.append(0.0)
    return (
        np.array(kind, dtype=np.int64), np.array(ia, dtype=np.int64), np.array(ib, dtype=np.int64),
        np.array(c0, dtype=float), np.array(c1, dtype=float),
        np.array([p.log for p in ps.free], dtype=bool), np.array([p.lower for p in ps.free], dtype=float),
        np.array([p.upper for p in ps.free], dtype=float),
    )


class CompiledProblem:
    """A fit's compiled entry points: `lm2` (compiled_lm.make_lm2) and `costs` (make_costs) of the
    model's compiled module, with their trailing arguments: `lm_tail` (parameter map, geometry rows,
    the model's series tolerance, tables) and `tail(tol)` the same at another series tolerance
    (the start grid's)."""

    __slots__ = ("_form", "_head", "costs", "lm2", "lm_tail")

    def __init__(self, module: Any, form: CompiledForm, head: tuple[Any, ...], tol: float) -> None:
        """`head`: the parameter map and the geometry rows."""
        self.lm2, self.costs, self._form, self._head = module.lm2, module.costs, form, head
        self.lm_tail = self.tail(tol)

    def tail(self, tol: float) -> tuple[Any, ...]:
        """The trailing arguments at series tolerance `tol`."""
        return (*self._head, float(tol), *self._form.tables(tol))


def context(model: Any, ps: ParameterSet, constants: Constants) -> CompiledProblem | None:
    """The compiled entry points for a prepared model with free coordinates `ps` and problem.py's
    `constants`, or None (no compiled form, a geometry it does not apply to, a parameter map it
    cannot express, no module)."""
    if not ps.free:
        return None
    got = model.compiled()
    if got is None:
        return None
    form, rows, tol = got
    pmap = parameter_map(ps, model.spec.param_names, model.spec.defaults())
    if pmap is None:
        return None
    module = solver(form, constants)
    if module is None:
        return None
    return CompiledProblem(module, form, (*pmap, rows), tol)
