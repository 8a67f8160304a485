"""The map's kernels compiled ahead of time (analysis/maps/kernels_compiled.py): the same results
as numba's JIT of the same functions, loaded without importing numba, arguments checked against
the compiled signatures, and numba's JIT where the modules cannot be built."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis.maps import kernels_compiled, scan_kernel
from analysis.maps.design import build_design
from analysis.maps.solve_corrected_bk import scan_nodes, trapezoid_weights
from analysis.maps.solve_vh import slope_bounds_to_beta

ROOT = Path(__file__).resolve().parents[2]
ANGLES = np.arange(0.0, 86.0, 5.0)


def _inputs(p: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(intensity float32 (J, P) with masked entries, its smoothed copy, t) of noisy corrected-bk
    pixels over the slope and n range."""
    from analysis.models import evaluate

    rng = np.random.default_rng(seed)
    d = build_design("corrected-bk", ANGLES)
    m = np.exp(rng.uniform(np.log(0.05), np.log(3.0), p))
    n = rng.uniform(1.05, 2.9, p)
    clean = np.asarray(evaluate("corrected-bk", ANGLES[:, None], slope=m[None, :], n=n[None, :]), dtype=float)
    clean *= 3e3 / clean.max(axis=0)
    vals = rng.poisson(clean).astype(np.float32)
    vals[rng.random(vals.shape) < 0.05] = np.nan
    vals[:, :3] = np.nan
    smooth = (clean * rng.uniform(0.95, 1.05, clean.shape)).astype(np.float32)
    return vals, smooth, d.t.astype(np.float64)


def _run_all(k: object, vals: np.ndarray, smooth: np.ndarray, t: np.ndarray) -> list[np.ndarray]:
    """Every kernel once, chained as the solver chains them; all outputs."""
    d = build_design("corrected-bk", ANGLES)
    w, log_i, corr = (np.empty(vals.shape) for _ in range(3))
    k.entry_weights(vals, smooth, 0.7, 4.0, 25.0, w, log_i, corr)
    y = np.where(w > 0, np.log(log_i) + corr, 0.0)
    bb = slope_bounds_to_beta((0.01, 10.0))
    z = np.log(scan_nodes((1.0001, 3.0), 24) - 1.0)
    nodes = 1.0 + np.exp(z)
    lv, dv = d.table(nodes)
    lk, dk = np.ascontiguousarray(lv.T), np.ascontiguousarray(dv.T)
    p = y.shape[1]
    chi2, beta = (np.empty((z.size, p)) for _ in range(2))
    starts, second = np.empty((6, p)), np.empty(p, dtype=np.int64)
    k.scan_starts(y, w, t, lk, dk, nodes, z, bb[0], bb[1], 0.05, chi2, beta, starts, second)
    cols = np.arange(p)
    out, iters = np.empty((12, p)), np.zeros(p, dtype=np.int64)
    tab = d.table
    k.refine(y, w, t, tab.by_interval, tab._z0, tab._h, bb[0], bb[1], float(z[0]), float(z[-1]), 1e-4, 30,
             cols, starts[0].copy(), starts[1].copy(), starts[2].copy(), out, iters)
    # finish: the first 40 pixels' second starts appended as extra columns (their lower χ² picked)
    alt = np.arange(40, dtype=np.int64)
    both = np.concatenate([cols, alt])
    ref, it2 = np.empty((12, both.size)), np.zeros(both.size, dtype=np.int64)
    z2 = np.concatenate([starts[0], starts[3][:40]])
    lo2, hi2 = np.concatenate([starts[1], starts[4][:40]]), np.concatenate([starts[2], starts[5][:40]])
    k.refine(y, w, t, tab.by_interval, tab._z0, tab._h, bb[0], bb[1], float(z[0]), float(z[-1]), 1e-4, 30,
             both, z2, lo2, hi2, ref, it2)
    res = np.empty((11, p))
    k.finish(ref, it2, alt, chi2, beta, nodes, trapezoid_weights(nodes), np.gradient(nodes), bb[0], bb[1],
             1.0001, 3.0, 1e-9, 1e-9, 0, res)
    return [w, log_i, corr, chi2, beta, starts, second, out, iters, ref, it2, res]


def test_the_compiled_modules_give_the_jit_kernels_results_bit_for_bit() -> None:
    """Compiled from the same functions with the same options for the same processor: every output
    of every kernel equal, on float32 strips (views, as the fit's strips are) and float64 input."""
    k = kernels_compiled.kernels()
    assert k.compiled
    vals, smooth, t = _inputs(1500, 3)
    for v, s in ((vals, smooth), (vals.astype(np.float64), smooth.astype(np.float64))):
        a = _run_all(k, v, s, t)
        b = _run_all(scan_kernel, v, s, t)
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y, equal_nan=True)
    # a strided view of the intensities (a strip of a stack, frames picked): the same weights
    stack = np.stack([vals, vals * 2], axis=1)[:, 0]
    w1, w2 = (np.empty(vals.shape) for _ in range(2))
    rest = [np.empty(vals.shape) for _ in range(4)]
    k.entry_weights(stack, smooth, 0.7, 4.0, 25.0, w1, rest[0], rest[1])
    scan_kernel.entry_weights(vals, smooth, 0.7, 4.0, 25.0, w2, rest[2], rest[3])
    assert not stack.flags.c_contiguous and np.array_equal(w1, w2)


def test_a_loaded_module_does_not_import_numba() -> None:
    """A command pays neither numba's import nor its registries (scipy.linalg among them) once the
    modules are built: a fresh process fits corrected-bk pixels without importing numba."""
    kernels_compiled.kernels()  # builds the modules if this installation has none yet
    code = (
        "import sys, numpy as np\n"
        "from analysis.maps.design import build_design\n"
        "from analysis.maps.solve_corrected_bk import fit_corrected_bk\n"
        "a = np.arange(0.0, 86.0, 5.0); d = build_design('corrected-bk', a)\n"
        "y = d.table(np.array([1.5]))[0][:, 0] - 0.2 * d.t\n"
        "f = fit_corrected_bk(np.repeat(y[:, None], 4, axis=1), np.ones((a.size, 4)), d.t, d.table)\n"
        "print('numba' in sys.modules, 'scipy.linalg' in sys.modules, round(float(f.n[0]), 6))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["False", "False", "1.5"]


def test_arguments_the_compiled_signature_cannot_read_are_refused() -> None:
    """A compiled function reads memory as declared: a wrong dtype, rank or a non-contiguous array
    where a C-contiguous one is compiled is a TypeError, never a silent misread."""
    k = kernels_compiled.kernels()
    vals, smooth, t = _inputs(20, 4)
    good = [np.empty(vals.shape) for _ in range(3)]
    with pytest.raises(TypeError, match="argument 5"):
        k.entry_weights(vals, smooth, 0.7, 4.0, 25.0, good[0][:, ::2], good[1], good[2])
    with pytest.raises(TypeError, match="argument 7"):
        k.entry_weights(vals, smooth, 0.7, 4.0, 25.0, good[0], good[1], good[2].astype(np.float32))
    p, n = 20, 5
    y = np.zeros((n, p))
    args = [y, y, np.ones(n), np.zeros((2, 2, 2)), 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1e-4, 30, np.arange(p),
            np.ones(p), np.ones(p), np.ones(p), np.empty((12, p)), np.zeros(p, dtype=np.int64)]
    with pytest.raises(TypeError, match="argument 12"):
        k.refine(*args[:12], np.arange(p, dtype=np.int32), *args[13:])
    with pytest.raises(TypeError, match="argument 0"):
        k.refine(np.asfortranarray(y), *args[1:])


def test_jit_fallback_where_the_modules_cannot_be_built(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """No C compiler (a build that fails): a one-line warning and numba's JIT kernels; no module is
    left in the cache folder, only the failure's marker."""

    def no_compiler(fastmath: tuple[str, ...]) -> None:
        raise OSError("no C compiler")

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(kernels_compiled, "_njit_options", no_compiler)
    monkeypatch.setattr(kernels_compiled, "_KERNELS", None)
    with pytest.warns(UserWarning, match="ahead-of-time modules unavailable.*no C compiler"):
        k = kernels_compiled.kernels()
    assert not k.compiled and k.scan_starts is scan_kernel.scan_starts
    left = sorted(p.name.rsplit(".", 1)[-1] for p in tmp_path.glob(kernels_compiled.PREFIX + "*"))
    assert left == ["failed", "lock"]  # the failure's marker and the build's lock file, no module
