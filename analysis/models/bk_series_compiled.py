"""The B-K series kernel (bk_series_kernel.py) as an extension module compiled ahead of time, so that a
process that evaluates a series loads it in about a millisecond instead of importing numba and
loading numba's cache (~0.5-0.8 s CPU in every process, bench/results/series.md).

The module is built once per installation (and again whenever the kernel's source, numba or Python
change) with numba's ahead-of-time compiler (``numba.pycc``) from the same Python functions the JIT
path compiles, into the folder numba caches in (``NUMBA_CACHE_DIR``, else
``analysis/models/__pycache__``). The build takes a few seconds and needs a C compiler; it is
written to a temporary file and renamed into place, so concurrent processes never load a partial
file. It is compiled for the host CPU (``target_cpu = "host"``: AVX2 and FMA for the kernel's
vectorised exp, vexp.py; numba.pycc's default is the generic x86-64), so the CPU's model and flags
are part of the name's hash, as is vexp.py's source.
Where the build is impossible (no compiler, read-only folder) the kernel is numba's JIT
dispatcher with its own disk cache, as before. The compiled function holds the GIL while it runs
(the JIT dispatcher releases it); nothing in goniorig evaluates series from several threads.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

KERNEL_SOURCE = Path(__file__).with_name("bk_series_kernel.py")
# the kernel's own modules: their source is hashed into the module's name with the kernel's
SOURCES = (KERNEL_SOURCE, Path(__file__).with_name("vexp.py"))
PREFIX = "bk_series_aot_"
# the one signature bk_series._series calls (C-contiguous, writable arrays: bk_series._flat)
SIGNATURE = ("i8(b1, f8[::1], f8[::1], f8, b1, f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], "
             "i8[::1], b1[::1])")


def cache_dir() -> Path:
    """Where the compiled module lives: numba's cache folder."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else Path(__file__).with_name("__pycache__")


def _numba_stamp() -> str:
    """numba's installation, without importing it (nor importlib.metadata: ~50 ms): the path, size
    and modification time of its __init__.py, which an upgrade or a reinstall changes."""
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        raise ImportError("numba is not installed")
    st = os.stat(spec.origin)
    return f"{spec.origin}:{st.st_size}:{st.st_mtime_ns}"


def _cpu_stamp() -> str:
    """The processor the module is compiled for (it is built for the host's instruction set: AVX2
    where there is one, for the kernel's vectorised exp): /proc/cpuinfo's model name and flags
    (cheap to read), else platform.processor(). A module built on one machine is never loaded on
    another with a different CPU (a shared installation folder)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    return "\n".join([ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))][:2])


def module_path() -> Path:
    """The compiled module's file, named by a hash of everything that makes it valid: the kernel's
    source and its vector exp's, this signature, numba's installation, the interpreter and the CPU."""
    h = hashlib.sha256()
    for src in SOURCES:
        h.update(src.read_bytes())
    for part in (SIGNATURE, _numba_stamp(), sys.version, platform.machine(), _cpu_stamp()):
        h.update(part.encode())
    return cache_dir() / f"{PREFIX}{h.hexdigest()[:16]}{importlib.machinery.EXTENSION_SUFFIXES[0]}"


def _module_name(path: Path) -> str:
    return path.name.split(".", 1)[0]


def _load(path: Path) -> Callable[..., int]:
    spec = importlib.util.spec_from_file_location(_module_name(path), path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path}: not an extension module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.series_kernel


def build(path: Path) -> None:
    """Compile the kernel into the extension module ``path`` (numba.pycc; imports numba)."""
    import tempfile  # only here: its import is ~5 ms of every process's first series call

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc announces its future deprecation
        from numba.pycc import CC

        from . import bk_series_kernel

        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
            cc = CC(_module_name(path))
            cc.output_dir = tmp
            cc.verbose = False
            cc.target_cpu = "host"  # numba.pycc's default is the generic x86-64 (SSE2, no FMA)
            cc.export("series_kernel", SIGNATURE)(bk_series_kernel.series_kernel.py_func)
            cc.compile()
            built = next(Path(tmp).glob(_module_name(path) + ".*"))
            os.replace(built, path)


def load_kernel() -> Callable[..., Any]:
    """The compiled series kernel: the cached extension module, built first if there is none; numba's
    JIT dispatcher where it cannot be built."""
    path = module_path()
    try:
        if not path.exists():
            build(path)
        return _load(path)
    except Exception as exc:  # no C compiler, read-only folder, a failed link: the JIT path works
        warnings.warn(f"B-K series: ahead-of-time kernel unavailable ({type(exc).__name__}: {exc}); "
                      "using numba's JIT", stacklevel=2)
        from .bk_series_kernel import series_kernel

        return series_kernel
