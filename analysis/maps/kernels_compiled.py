"""The map's compiled kernels (scan_kernel.py) as extension modules compiled ahead of time, so that
`gonio analyze --map` loads them in about a millisecond instead of importing numba and loading
numba's cache: ~0.9-1.0 s of CPU in every command (numba's import ~0.35 s; its first cached
kernel ~0.55 s, most of it numba's registries, which import scipy.linalg), held under the GIL
beside the frames' decoding and the window analysis.

As for the B-K series kernel (`analysis.models.bk_series_compiled`): built once per installation
(and again whenever scan_kernel.py, numba, Python or the processor change) with numba's
ahead-of-time compiler (``numba.pycc``) from the same Python functions the JIT path compiles,
by analysis/aot.py (the shared naming, lock, failure marker and the install step ``python -m
analysis.prebuild``), into numba's cache folder (``NUMBA_CACHE_DIR``, else ``analysis/__pycache__``).
Each module is compiled with the options of its functions' ``@njit`` (nogil: the wrapper releases
the GIL around the call, so the fit's strips run on every core; error_model "numpy";
the scan's fastmath flags) for the host processor, as the JIT compiles them: the same machine
code paths, the same results (tests/analysis/test_map_kernels_compiled.py). numba.pycc takes
one option set per module, so the scan (fastmath) and the other kernels are two modules.
Where the build is impossible (no C compiler, read-only folder, an earlier failure's marker) the
kernels are numba's JIT dispatchers with their disk cache, as before.

`kernels()` returns a namespace with scan_starts, refine, finish and entry_weights (the
last dispatching on float32 / float64 input); arguments as in scan_kernel.py, checked here for
the dtype and layout each compiled signature needs (a compiled function does not check them).
"""

from __future__ import annotations

import contextlib
import re
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from analysis import aot

KERNEL_SOURCE = Path(__file__).with_name("scan_kernel.py")
# the sources compiled into the modules (the marginal variance's vectorised exp: vexp.py)
SOURCES = (KERNEL_SOURCE, Path(__file__).resolve().parents[1] / "models" / "vexp.py")
PREFIX = "map_kernels_aot_"

_C2 = "f8[:,::1]"
_C1 = "f8[::1]"
_I1 = "i8[::1]"
# (module part, fastmath flags of its functions' @njit, {exported name: (kernel, signature)})
MODULES = (
    (
        "scan",
        ("contract", "reassoc"),
        {
            "scan_starts": (
                "scan_starts",
                f"void({_C2}, {_C2}, {_C1}, {_C2}, {_C2}, {_C1}, {_C1}, f8, f8, f8, {_C2}, {_C2}, {_C2}, "
                f"{_I1})",
            )
        },
    ),
    (
        "fit",
        (),
        {
            "refine": (
                "refine",
                f"void({_C2}, {_C2}, {_C1}, f8[:,:,::1], f8, f8, f8, f8, f8, f8, f8, i8, {_I1}, {_C1}, "
                f"{_C1}, {_C1}, {_C2}, {_I1})",
            ),
            "finish": (
                "finish",
                f"void({_C2}, {_I1}, {_I1}, {_C2}, {_C2}, {_C1}, {_C1}, {_C1}, f8, f8, f8, f8, f8, f8, i8, "
                f"{_C2})",
            ),
            # the intensities in any strides (a strip of the stack is a view), float32 or float64
            "entry_weights_f4": ("entry_weights", f"void(f4[:,:], f4[:,:], f8, f8, f8, {_C2}, {_C2}, {_C2})"),
            "entry_weights_f8": ("entry_weights", f"void(f8[:,:], f8[:,:], f8, f8, f8, {_C2}, {_C2}, {_C2})"),
        },
    ),
)


def module_path(part: str) -> Path:
    """The compiled module of one part, named by a hash of everything that makes it valid."""
    _, fastmath, exports = next(m for m in MODULES if m[0] == part)
    return aot.module_path(f"{PREFIX}{part}_", SOURCES, (repr((fastmath, sorted(exports.items()))),))


@contextlib.contextmanager
def _njit_options(fastmath: tuple[str, ...]) -> Iterator[None]:
    """numba.pycc compiles every export with one `Flags()` of its own, without the @njit options;
    they are set for this build only (under numba's compiler lock, which pycc's compile holds too,
    so no other build in the process sees them)."""
    from numba.core import cpu
    from numba.core.compiler import Flags
    from numba.core.compiler_lock import global_compiler_lock
    from numba.pycc import compiler as pycc_compiler

    def flags() -> Flags:
        f = Flags()
        f.release_gil = True  # @njit(nogil=True)
        f.error_model = "numpy"
        if fastmath:
            f.fastmath = cpu.FastMathOptions(set(fastmath))
        return f

    with global_compiler_lock:
        saved = pycc_compiler.Flags
        pycc_compiler.Flags = flags
        try:
            yield
        finally:
            pycc_compiler.Flags = saved


def target(part: str) -> aot.Target:
    """One part of MODULES as an analysis/aot.py target (its build and the install step)."""
    _, fastmath, exports = next(m for m in MODULES if m[0] == part)

    def configure(cc: Any) -> None:
        from analysis.maps import scan_kernel

        for exported, (kernel, signature) in exports.items():
            cc.export(exported, signature)(getattr(scan_kernel, kernel).py_func)

    return aot.Target(f"map kernels {part}", module_path(part), configure,
                      lambda: _njit_options(fastmath))


def targets() -> list[aot.Target]:
    """Every part's target."""
    return [target(part) for part, _, _ in MODULES]


_DTYPES = {"f8": np.dtype(np.float64), "f4": np.dtype(np.float32), "i8": np.dtype(np.int64)}


def _arg_types(signature: str) -> list[tuple[np.dtype, int, bool] | None]:
    """Per argument of a signature "void(f8[:, ::1], f8, ...)": (dtype, ndim, C-contiguous) of an
    array, None for a scalar."""
    out: list[tuple[np.dtype, int, bool] | None] = []
    for kind, dims in re.findall(r"(f8|f4|i8)(\[[^\]]*\])?", signature.split("(", 1)[1]):
        out.append((_DTYPES[kind], dims.count(":") - dims.count("::"), "::1" in dims) if dims else None)
    return out


def _checked(fn: Callable[..., None], signature: str) -> Callable[..., None]:
    """fn with its array arguments checked against the signature: a compiled function reads the
    memory as declared (no dispatch on the argument types as numba's JIT does)."""
    types = _arg_types(signature)

    def call(*args: Any) -> None:
        if len(args) != len(types):
            raise TypeError(f"compiled map kernel: {len(args)} arguments for {len(types)}")
        for k, (a, t) in enumerate(zip(args, types, strict=True)):
            if t is None:
                continue
            dtype, ndim, contiguous = t
            if not isinstance(a, np.ndarray) or a.dtype != dtype or a.ndim != ndim:
                raise TypeError(f"compiled map kernel: argument {k} is not a {ndim}-d {dtype} array")
            if contiguous and not a.flags.c_contiguous:
                raise TypeError(f"compiled map kernel: argument {k} is not C-contiguous")
        fn(*args)

    return call


def _entry_weights(f4: Callable[..., None], f8: Callable[..., None]) -> Callable[..., None]:
    """entry_weights on float32 or float64 intensities (any strides); other dtypes as float64."""

    def entry_weights(vals: np.ndarray, smooth: np.ndarray, *rest: Any) -> None:
        vals, smooth = np.asarray(vals), np.asarray(smooth)
        if vals.dtype == np.float32 and smooth.dtype == np.float32:
            f4(vals, smooth, *rest)
        else:
            f8(vals.astype(np.float64, copy=False), smooth.astype(np.float64, copy=False), *rest)

    return entry_weights


_LOCK = threading.Lock()
_KERNELS: SimpleNamespace | None = None


def kernels() -> SimpleNamespace:
    """The compiled kernels (module docstring): the cached extension modules, built first where
    there are none; numba's JIT dispatchers where they cannot be built."""
    global _KERNELS
    with _LOCK:
        if _KERNELS is None:
            _KERNELS = _compiled_or_jit()
        return _KERNELS


def _compiled_or_jit() -> SimpleNamespace:
    mods = {}
    for part, _, _ in MODULES:
        mod = aot.obtain(lambda part=part: target(part), "map kernels: ahead-of-time modules", "numba's JIT")
        if mod is None:
            break
        mods[part] = mod
    else:
        scan, fit = mods["scan"], mods["fit"]
        sig = {name: signature for _, _, exports in MODULES for name, (_, signature) in exports.items()}
        return SimpleNamespace(
            scan_starts=_checked(scan.scan_starts, sig["scan_starts"]),
            refine=_checked(fit.refine, sig["refine"]),
            finish=_checked(fit.finish, sig["finish"]),
            entry_weights=_entry_weights(
                _checked(fit.entry_weights_f4, sig["entry_weights_f4"]),
                _checked(fit.entry_weights_f8, sig["entry_weights_f8"]),
            ),
            compiled=True,
        )
    from analysis.maps import scan_kernel

    return SimpleNamespace(
        scan_starts=scan_kernel.scan_starts,
        refine=scan_kernel.refine,
        finish=scan_kernel.finish,
        entry_weights=scan_kernel.entry_weights,
        compiled=False,
    )
