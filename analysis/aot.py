"""Ahead-of-time builds of goniorig's compiled modules (numba.pycc extension modules), in one place:
the B-K series kernel (analysis/models/bk_series_compiled.py), the fitter's compiled solvers
(analysis/fitting/compiled.py, one per registry CompiledForm) and the map's scan kernels
(analysis/maps/kernels_compiled.py). Each of those keeps only its exports, signatures, options and
hash parts; this module names, builds and loads the files.

- **Name** (`module_path`): a hash of the module's sources, its own parts (signatures, options) and
  what makes a compiled file valid on this installation (`host_stamps`: numba's installation,
  without importing numba; the interpreter; the machine; the CPU's model and flags, since every
  module is compiled for the host's instruction set). Any change gives a new name: a rebuild.
- **Build** (`build`): the cache folder's writability is checked first (a temporary build folder
  is made in it) before numba is imported; an ``fcntl.flock`` on ``<path>.lock`` is held around
  re-checking that the file is still absent and building it, so a second process waits and then
  loads the first one's module; the module is compiled into the temporary folder and renamed into
  place (``os.replace``: no process ever loads a partial file). A failed build writes
  ``<path>.failed`` (its one-line reason); while that marker exists no process builds again, nor
  imports numba for it: `obtain` warns once per process that the JIT/Python fallback is used and
  that deleting the marker retries.
- **Install** (``python -m analysis.prebuild``; the Makefile runs it after ``pip install``):
  builds every module, two at a time in separate processes, one line per module (built / cached /
  failed, wall and CPU seconds); it always exits 0, since every module has a working fallback.
- **Stale modules** (`stale_files`): every change of a source or of the installation leaves the
  old file behind (0.5-0.9 MB each). The install step counts those of its own families (a current
  target's name with another hash) and ``python -m analysis.prebuild --prune`` deletes them with
  their lock and failure files. Never automatic: a ``NUMBA_CACHE_DIR`` shared by two checkouts
  holds modules that are stale for one and current for the other.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

_WARNED: set[tuple[str, Path | None]] = set()


class BuildFailed(RuntimeError):
    """A module whose earlier build failed (its ``.failed`` marker exists): not built again."""


@dataclass(frozen=True)
class Target:
    """One compiled module: its file, `configure(cc)` adding its exports to a numba.pycc CC, and
    optionally `around()`, a context entered around ``cc.compile()`` (compiler options)."""

    name: str
    path: Path
    configure: Callable[[Any], None] = field(repr=False)
    around: Callable[[], AbstractContextManager[Any]] | None = field(default=None, repr=False)


def cache_dir() -> Path:
    """Where the compiled modules live: numba's cache folder (``NUMBA_CACHE_DIR``), else
    ``analysis/__pycache__``."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else Path(__file__).with_name("__pycache__")


def numba_stamp() -> str:
    """numba's installation, without importing it (nor importlib.metadata: ~50 ms): the path, size
    and modification time of its __init__.py, which an upgrade or a reinstall changes."""
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        raise ImportError("numba is not installed")
    st = os.stat(spec.origin)
    return f"{spec.origin}:{st.st_size}:{st.st_mtime_ns}"


def cpu_stamp() -> str:
    """The processor the modules are compiled for (``target_cpu = "host"``): /proc/cpuinfo's first
    model name and flags lines, else platform.processor(). A module built on one machine is never
    loaded on another with a different CPU (a shared installation folder)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    return "\n".join([ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))][:2])


@functools.cache
def host_stamps() -> tuple[str, ...]:
    """What makes a compiled file valid here besides its sources: numba, the interpreter, the machine
    and the CPU."""
    return (numba_stamp(), sys.version, platform.machine(), cpu_stamp())


def module_path(prefix: str, sources: Iterable[Path], parts: Iterable[str]) -> Path:
    """The compiled module's file in `cache_dir()`: `prefix` and a hash of the `sources` files'
    bytes, the module's own `parts` (signatures, options) and `host_stamps()`."""
    h = hashlib.sha256()
    for src in sources:
        h.update(Path(src).read_bytes())
    for part in (*parts, *host_stamps()):
        h.update(part.encode())
    return cache_dir() / f"{prefix}{h.hexdigest()[:16]}{importlib.machinery.EXTENSION_SUFFIXES[0]}"


def source_file(module: str) -> Path:
    """The source file of an importable module (found without importing it)."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ImportError(f"{module}: not found")
    return Path(spec.origin)


_HASH = 16  # hex digits of a module's hash (module_path)


def _family(path: Path) -> str:
    """A module file's name without its hash and extension suffix (module_path's prefix)."""
    return path.name[: -len(importlib.machinery.EXTENSION_SUFFIXES[0]) - _HASH]


def stale_files(current: Iterable[Path]) -> list[Path]:
    """The files in the folder of the `current` module paths that belong to one of their families
    (the same prefix, another 16-digit hash, the same extension suffix; with their ``.lock`` and
    ``.failed`` files) but are none of them: modules of older sources or installations."""
    current = [Path(p) for p in current]
    if not current:
        return []
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    families = {_family(p) for p in current}
    keep = {p.name for p in current}
    found = []
    folder = current[0].parent
    if not folder.is_dir():
        return []
    for f in sorted(folder.iterdir()):
        base = f.name
        for tail in (".lock", ".failed"):
            base = base.removesuffix(tail)
        if base in keep or not base.endswith(suffix):
            continue
        stem = base[: -len(suffix)]
        digest = stem[-_HASH:]
        hexadecimal = len(digest) == _HASH and all(c in "0123456789abcdef" for c in digest)
        if hexadecimal and stem[:-_HASH] in families:
            found.append(f)
    return found


def _module_name(path: Path) -> str:
    return path.name.split(".", 1)[0]


def _marker(path: Path) -> Path:
    return path.with_name(path.name + ".failed")


def load(path: Path) -> ModuleType:
    """The extension module at `path`, imported under its file's stem."""
    spec = importlib.util.spec_from_file_location(_module_name(path), path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path}: not an extension module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check_marker(path: Path) -> None:
    marker = _marker(path)
    if marker.exists():
        try:
            reason = marker.read_text().strip() or "unknown reason"
        except OSError as exc:
            reason = f"unreadable marker ({exc})"
        raise BuildFailed(f"an earlier build failed: {reason}; delete {marker} to retry")


@contextlib.contextmanager
def _locked(lock: Path) -> Iterator[None]:
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def build(path: Path, configure: Callable[[Any], None],
          around: Callable[[], AbstractContextManager[Any]] | None = None) -> bool:
    """Build the extension module `path` (module docstring): `configure(cc)` exports its functions
    on a numba.pycc CC compiling for the host CPU; `around()` is entered around ``cc.compile()``.
    True if this call built it, False if it existed (or another process built it meanwhile).
    Raises BuildFailed while ``<path>.failed`` exists, OSError where the folder is not writable
    (both before numba is imported), and the build's own error after writing the marker."""
    if path.exists():
        return False
    _check_marker(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    import shutil  # build-only imports (~10 ms a process where the module is built already)
    import tempfile

    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp, \
            _locked(path.with_name(path.name + ".lock")):
        if path.exists():  # built by another process while this one waited for the lock
            return False
        _check_marker(path)
        name = _module_name(path)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # numba.pycc announces its future deprecation
                from numba.pycc import CC

                cc = CC(name)
                cc.output_dir = tmp
                cc.verbose = False
                cc.target_cpu = "host"  # numba.pycc's default is the generic x86-64 (SSE2, no FMA)
                configure(cc)
                with around() if around is not None else contextlib.nullcontext():
                    cc.compile()
            built = next(Path(tmp).glob(name + ".*"))
            os.replace(built, path)
        except Exception as exc:
            reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:500]
            _marker(path).write_text(reason + "\n")
            for left in Path(tempfile.gettempdir()).glob(f"pycc-build-{name}-*"):
                shutil.rmtree(left, ignore_errors=True)  # pycc leaves its folder when it fails
            raise
    return True


def obtain(make: Callable[[], Target], what: str, fallback: str) -> ModuleType | None:
    """The module of the target `make()` names, built first if there is none; None where it cannot
    be named (no numba), built or loaded, with one warning per process and file naming the
    `fallback` (and the marker to delete to retry)."""
    path = None
    try:
        target = make()
        path = target.path
        build(target.path, target.configure, target.around)
        return load(target.path)
    except Exception as exc:  # no C compiler, read-only folder, a failed link: the fallback works
        if (what, path) not in _WARNED:
            _WARNED.add((what, path))
            retry = ""
            if path is not None and not isinstance(exc, BuildFailed) and _marker(path).exists():
                retry = f"; delete {_marker(path)} to retry"
            warnings.warn(f"{what} unavailable ({type(exc).__name__}: {exc}); using {fallback}{retry}",
                          stacklevel=3)
        return None
