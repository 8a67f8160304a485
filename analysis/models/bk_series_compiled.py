"""The B-K series kernel (bk_series_kernel.py) as an extension module compiled ahead of time, so that a
process that evaluates a series loads it in about a millisecond instead of importing numba and
loading numba's cache (~0.5-0.8 s CPU in every process, bench/results/series.md).

The module is built once per installation (and again whenever the kernel's source, numba or Python
change) with numba's ahead-of-time compiler (``numba.pycc``) from the same Python functions the JIT
path compiles, by analysis/aot.py (the shared naming, lock, failure marker and the install step
``python -m analysis.prebuild``), into numba's cache folder (``NUMBA_CACHE_DIR``, else
``analysis/__pycache__``). The build takes 31-42 s of CPU (measured), needs a C compiler and is for
the host CPU (``target_cpu = "host"``: AVX2 and FMA for the kernel's vectorised exp, vexp.py;
numba.pycc's default is the generic x86-64), so the CPU's model and flags are part of the name's
hash, as is vexp.py's source. Where the build is impossible (no compiler, read-only folder, an
earlier failure's marker) the kernel is numba's JIT dispatcher with its own disk cache, as before.
The compiled function holds the GIL while it runs (the JIT dispatcher releases it); nothing in
goniorig evaluates series from several threads.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from analysis import aot

KERNEL_SOURCE = Path(__file__).with_name("bk_series_kernel.py")
# the kernel's own modules: their source is hashed into the module's name with the kernel's
SOURCES = (KERNEL_SOURCE, Path(__file__).with_name("vexp.py"))
PREFIX = "bk_series_aot_"
# the one signature bk_series._series calls (C-contiguous, writable arrays: bk_series._flat)
SIGNATURE = ("i8(b1, f8[::1], f8[::1], f8, b1, f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], "
             "i8[::1], b1[::1])")


def module_path() -> Path:
    """The compiled module's file, named by a hash of everything that makes it valid: the kernel's
    source and its vector exp's, this signature, numba's installation, the interpreter and the CPU."""
    return aot.module_path(PREFIX, SOURCES, (SIGNATURE,))


def _configure(cc: Any) -> None:
    from . import bk_series_kernel

    cc.export("series_kernel", SIGNATURE)(bk_series_kernel.series_kernel.py_func)


def target() -> aot.Target:
    """The kernel's module for analysis/aot.py (its build and the install step)."""
    return aot.Target("series kernel", module_path(), _configure)


def load_kernel() -> Callable[..., Any]:
    """The compiled series kernel: the cached extension module, built first if there is none; numba's
    JIT dispatcher where it cannot be built."""
    mod = aot.obtain(target, "B-K series: ahead-of-time kernel", "numba's JIT")
    if mod is not None:
        return mod.series_kernel
    from .bk_series_kernel import series_kernel

    return series_kernel
