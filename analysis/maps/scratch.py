"""Work buffers that a thread reuses from one strip of a map fit to the next.

A fresh (angles × pixels) float64 array can cost its page faults when first written (strips fitted
on the main thread at 2 MP: ~4900 minor faults, ~19 MB of new pages, per 16384-pixel strip; on the
fit's pool threads glibc mostly reuses freed memory, and the buffers saved ~6 ms of ~45 ms CPU
per strip there, with the scan's dχ²/dz no longer stored); a strip's work arrays are the same size
every time, so each thread keeps one buffer per use and hands out a view of it.
Buffers larger than `_MAX_CACHED` elements are not kept (a caller fitting
a whole large image at once gets plain arrays), and a thread's buffers go with the thread (the fit's
pool threads end with the fit).
"""

from __future__ import annotations

import threading

import numpy as np

_MAX_CACHED = 1 << 22  # elements (32 MiB of float64) per buffer at most
_LOCAL = threading.local()


def buffer(name: str, shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray:
    """An uninitialised C-contiguous array of `shape`, the same memory each time this thread asks
    for `name` (grown when too small): the caller must not use it after its next request of the
    same name, nor return it to a caller that keeps it."""
    size = int(np.prod(shape))
    if size > _MAX_CACHED:
        return np.empty(shape, dtype)
    pool = getattr(_LOCAL, "pool", None)
    if pool is None:
        pool = _LOCAL.pool = {}
    key = (name, np.dtype(dtype).str)
    flat = pool.get(key)
    if flat is None or flat.size < size:
        flat = pool[key] = np.empty(size, dtype)
    return flat[:size].reshape(shape)
