"""Work-precision of the B-K diffuse series (analysis.models.bk_series), before and after.

Metric. "np.exp-equivalents per point": the CPU time of one call on an array of N points divided
by the CPU time of one `np.exp` on a float array of the same N, measured in alternating rounds in
the same process (the best time of each over the rounds: see exp_equivalents for why not the median
of the rounds' ratios). A value of 30 means one evaluation costs as much as 30 exponentials.

Samples. "mixed": the issue's mixed-regime sample, co-located geometry: sigma log-uniform in
[1e-3, 20] um, sigma/T log-uniform in [0.03, 5], lambda uniform in [0.4, 0.8] um, theta uniform in
[0, 85] deg, so g = (2 k sigma cos theta)^2 and vxy T = 2 k T sin theta. "engine": g log-uniform in
[1e-8, 1e8] with vxy T spanning the Poisson, the q-shifted and the m = 1 peak (as the unit tests).

Errors. Against mpmath (tests/models/series_reference.py, 30 digits) on a small subset of both
samples plus the extremes; and, densely, against the previous engine at tol 1e-15 (whose own error
against mpmath is measured on the same subset in the same run). Errors are |ln S - ln S_ref|, the
relative error of S, or that divided by |ln S_ref| where S is not a normal double.

Baseline. The numpy engine of commit BASELINE_COMMIT, loaded from git into a temporary module and
timed in the same run on the same points. Cold start: subprocesses with an empty and a filled numba
cache, and `gonio model` with and without a series model.
Run as a script it writes bench/results/series.md and bench/series.png.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "models"))

BASELINE_COMMIT = "80abeead32faa52599e6f458679c0c192ca76202"  # numpy log-space engine (issue 10)
# the compiled kernel before the SERIES7 revision (its JIT form, timed in the same run on the same points)
KERNEL_COMMIT = "0a522443393ad73aa906ec4f74113aa34787cc0c"
KERNEL = "analysis/models/bk_series_kernel.py"
ENGINE = "analysis/models/bk_series.py"
TOLS = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12, 1e-14, 1e-15)
TARGET_TOL = 1e-10
TARGET_EXP_EQ = 30.0
N_REF = 35  # mpmath points per sample (g > 3e4 costs ~0.5 s each)
N_DENSE = 20_000  # points per sample for the dense check and the throughput
SIZES = (18, 1000, 20_000)


def mixed_sample(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The issue's mixed-regime sample (co-located): returns (g, vxy T)."""
    sigma = 10 ** rng.uniform(-3.0, np.log10(20.0), n)
    slope = 10 ** rng.uniform(np.log10(0.03), np.log10(5.0), n)
    lam = rng.uniform(0.4, 0.8, n)
    th = np.radians(rng.uniform(0.0, 85.0, n))
    k = 2.0 * np.pi / lam
    return (2.0 * k * sigma * np.cos(th)) ** 2, 2.0 * k * (sigma / slope) * np.sin(th)


def sandpaper_sample(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The demo's fit regime (configs/sim-sandpaper.toml: very rough, lambda 0.4 um, 19 angles
    0-90 deg in 5 deg steps): sigma log-uniform in [0.3, 30] um, sigma/T in [0.1, 3]; (g, vxy T)."""
    sigma = 10 ** rng.uniform(np.log10(0.3), np.log10(30.0), n)
    slope = 10 ** rng.uniform(-1.0, np.log10(3.0), n)
    th = np.radians(rng.choice(np.arange(0.0, 91.0, 5.0), n))
    k = 2.0 * np.pi / 0.4
    return (2.0 * k * sigma * np.cos(th)) ** 2, 2.0 * k * (sigma / slope) * np.sin(th)


def engine_sample(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """g log-uniform in [1e-8, 1e8]; q^2/(4g) log-uniform in [1e-6, 1e3] plus 10^U(-3, 1.5)."""
    g = 10 ** rng.uniform(-8.0, 8.0, n)
    q = np.sqrt(4 * g * 10 ** rng.uniform(-6.0, 3.0, n)) + 10 ** rng.uniform(-3.0, 1.5, n)
    return g, q


def _baseline_module():
    """The engine of BASELINE_COMMIT as a module (None, with the reason, if git cannot show it)."""
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{BASELINE_COMMIT}:{ENGINE}"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        return None, f"baseline not available ({exc})"
    path = Path(tempfile.mkdtemp()) / "bk_series_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("bk_series_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bk_series_baseline"] = mod  # dataclasses look their module up
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod, ""


def _jit_gaussian(commit: str | None):
    """gaussian_series through the JIT form (numba, not cached) of the kernel at ``commit`` (None: the
    working tree's), with today's tables (which the kernel of KERNEL_COMMIT shares); or None with the
    reason. Both sides of the before/after comparison are compiled the same way."""
    if commit is None:
        src = (ROOT / KERNEL).read_text()
    else:
        try:
            src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{KERNEL}"],
                                 capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError) as exc:
            return None, f"kernel of {commit[:7]} not available ({exc})"
    name = f"bk_series_kernel_{commit[:7] if commit else 'now'}"
    path = Path(tempfile.mkdtemp()) / f"{name}.py"
    path.write_text(src.replace("cache=True", "cache=False"))
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    from analysis.models import bk_series

    def gaussian(g: np.ndarray, q: np.ndarray, tol: float):
        tabs, gh, rules = bk_series._tables()
        level = "loose" if tol >= 1e-7 else ("mid" if tol >= 1e-11 else "tight")
        out = np.empty((3, g.size))
        nterms = np.empty(g.size, dtype=np.int64)
        quad = np.empty(g.size, dtype=np.bool_)
        mod.series_kernel(True, g, q, float(tol), False, tabs, gh, rules[level], out, nterms, quad)
        return out, nterms

    return gaussian, ""


def _integer_sum_gauss(g: np.ndarray, q: np.ndarray) -> np.ndarray:
    """ln S (gauss) from every integer term in double precision (log-sum-exp), for g <= ~100."""
    from scipy.special import gammaln

    m = np.arange(1.0, 400.0)[None, :]
    out = np.empty(g.size)
    for i in range(0, g.size, 1000):
        gg, qq = g[i:i + 1000, None], q[i:i + 1000, None]
        ell = m * np.log(gg) - gg - gammaln(m + 1.0) - np.log(m) - qq * qq / (4.0 * m)
        top = ell.max(axis=1)
        out[i:i + 1000] = top + np.log(np.exp(ell - top[:, None]).sum(axis=1))
    return out


def _near_cut(prev, now_jit) -> list[tuple]:  # noqa: ANN001 (the _jit_gaussian callables)
    """The proven stride rule's region (gauss, g 30..90, q = sqrt(g) 10^[-2, 0], 20000 points): per
    tol, (tol, before, now) with each (mean terms, max bound / tol, max error / tol vs the integer
    sum, best CPU ns per point of 3 alternating rounds)."""
    rng = np.random.default_rng(91)
    g = 10 ** rng.uniform(np.log10(30.0), np.log10(90.0), N_DENSE)
    q = np.sqrt(g) * 10 ** rng.uniform(-2.0, 0.0, N_DENSE)
    ref = _integer_sum_gauss(g, q)
    rows = []
    for tol in (1e-6, 1e-10):
        stats = {}
        ns: dict[str, list[float]] = {"prev": [], "now": []}
        for _ in range(3):
            for name, fn in (("prev", prev), ("now", now_jit)):
                t0 = time.process_time()
                fn(g, q, tol)
                ns[name].append((time.process_time() - t0) / g.size * 1e9)
        for name, fn in (("prev", prev), ("now", now_jit)):
            out, nterms = fn(g, q, tol)
            stats[name] = (float(nterms.mean()), float(out[2].max() / tol),
                           float(np.abs(out[0] - ref).max() / tol), min(ns[name]))
        rows.append((tol, stats["prev"], stats["now"]))
    return rows


def _fourier(g: float, q: float, theta: float) -> float:
    """|T(theta)|/S = |sum_m t_m e^(-i theta m)| / sum_m t_m (gauss, every term in double precision):
    at theta = 2 pi/h, the leading aliasing of the stride-h sum relative to S."""
    from scipy.special import gammaln

    m = np.arange(1.0, g + 40.0 * np.sqrt(g) + 10.0 * q + 200.0)
    ell = m * np.log(g) - g - gammaln(m + 1.0) - np.log(m) - q * q / (4.0 * m)
    t = np.exp(ell - ell.max())
    return float(abs(np.sum(t * np.exp(-1j * theta * m))) / np.sum(t))


def _peak_widths(g: np.ndarray, q: np.ndarray, now, prev) -> list[tuple]:
    """The peak class (neither decreasing from m = 1 nor Gauss-Hermite) by the width at its peak:
    (w from, to, points, median g, mean terms before (prev, or nan), now, share of all terms now,
    a typical (g, q) of the row and its |T(pi)|/S for the rows below w = 5)."""
    from analysis.models.bk_series_kernel import _d2, _peak_m

    p = q * q / 4.0
    lg = np.log(g)
    peak = ~(lg - np.log(4.0) + 0.5 * p <= 0.0) & ~now.quadrature
    idx = np.flatnonzero(peak)
    w = np.array([1.0 / np.sqrt(max(-_d2(True, _peak_m(True, g[i], lg[i], p[i]), p[i]), 1e-300))
                  for i in idx])
    n_before = prev(g, q, TARGET_TOL)[1][idx] if prev else np.full(idx.size, np.nan)
    n_now = now.n_terms[idx]
    total = now.n_terms.sum()
    rows = []
    for lo, hi in ((0, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 8), (8, 12), (12, 20), (20, 40), (40, 100)):
        sel = (w >= lo) & (w < hi)
        if not sel.any():
            continue
        typ, tpi = "", ""
        if hi <= 5:
            j = idx[sel][np.argsort(g[idx[sel]])[sel.sum() // 2]]
            typ = f"({g[j]:.3g}, {q[j]:.3g})"
            tpi = f"{_fourier(g[j], q[j], np.pi):.1e}, {_fourier(g[j], q[j], 2.0 * np.pi / 3.0):.1e}"
        rows.append((lo, hi, int(sel.sum()), float(np.median(g[idx[sel]])), float(n_before[sel].mean()),
                     float(n_now[sel].mean()), float(n_now[sel].sum() / total), typ, tpi))
    return rows


def _err(lv: np.ndarray, ref_log: np.ndarray) -> np.ndarray:
    """|ln S - ln S_ref|, divided by |ln S_ref| where S_ref is not a normal double."""
    d = np.abs(lv - ref_log)
    normal = np.abs(ref_log) < 690.0
    return np.where(normal, d, d / np.maximum(np.abs(ref_log), 1.0))


def _best_times(fn, g: np.ndarray, q: np.ndarray, tol: float, rounds: int) -> tuple[float, float]:
    """(best CPU seconds of one fn(g, q, tol) call, best CPU seconds of one np.exp on g.size floats)
    over ``rounds`` alternating rounds (calls of fewer than 20000 points repeated to ~20000 per round,
    np.exp ten times as often, the times per call)."""
    x = np.linspace(-30.0, 0.0, g.size)
    rep = max(1, 20_000 // g.size)
    best_s, best_e = np.inf, np.inf
    fn(g, q, tol)
    for _ in range(rounds):
        t0 = time.process_time()
        for _ in range(rep * 10):
            np.exp(x)
        best_e = min(best_e, (time.process_time() - t0) / (rep * 10))
        t0 = time.process_time()
        for _ in range(rep):
            fn(g, q, tol)
        best_s = min(best_s, (time.process_time() - t0) / rep)
    return best_s, best_e


def exp_equivalents(fn, g: np.ndarray, q: np.ndarray, tol: float, rounds: int = 21) -> tuple[float, float]:
    """(np.exp-equivalents per point, evaluations per CPU second) of fn(g, q, tol), see the docstring:
    the best CPU time of the call over the best CPU time of one np.exp on as many floats, both from
    the same alternating rounds. The CPU seconds of one np.exp per element are left in EXP_TIME[g.size].

    Why the best of each and not the median of the rounds' ratios (SERIES6): on this shared machine
    np.exp's time per element moves between ~5.3 ns (quiet) and ~8.5-10.5 ns (the other engineers'
    jobs running), the series kernel's by a smaller factor (~1.3; np.exp is vector throughput, the
    kernel is branches and latency), so a round's ratio depends on the load of that moment: the
    revision before reported 39 in its headline and 54 in the same run's before/after table, the
    same kernel measured in a busy and in a quiet stretch (np.exp 10.5 and 5.8 ns per element). The
    best times are the least disturbed of each, so the ratio is the quiet machine's, and it is the
    larger (the stricter) of the two."""
    best_s, best_e = _best_times(fn, g, q, tol, rounds)
    EXP_TIME[g.size] = best_e / g.size
    return best_s / best_e, g.size / best_s


EXP_TIME: dict[int, float] = {}


def _round_robin(calls: list[tuple], rounds: int = 15) -> tuple[list[float], float]:
    """Best CPU seconds of each call (fn, g, q, tol), all of the same size N, and of one np.exp on N
    floats, from ``rounds`` rounds that visit every call in turn, each after ten np.exp (SERIES6: one
    call's rounds measured back to back span ~0.2 s and may all fall into a busy stretch, np.exp at
    8.7 ns per element in one row against 5.4 in another of the same run; visiting them in turn
    spreads every call's rounds, and np.exp's, over the whole measurement, a few seconds)."""
    n = calls[0][1].size
    x = np.linspace(-30.0, 0.0, n)
    best = [np.inf] * len(calls)
    best_e = np.inf
    for fn, g, q, tol in calls:
        fn(g, q, tol)
    for _ in range(rounds):
        for i, (fn, g, q, tol) in enumerate(calls):
            t0 = time.process_time()
            for _ in range(10):
                np.exp(x)
            best_e = min(best_e, (time.process_time() - t0) / 10)
            t0 = time.process_time()
            fn(g, q, tol)
            best[i] = min(best[i], time.process_time() - t0)
    EXP_TIME[n] = best_e / n
    return best, best_e


def _cold_start() -> dict[str, tuple[float, float]]:
    """(wall, CPU) seconds in fresh interpreters: import; first call with an empty cache folder (the
    ahead-of-time module is built: numba import + compile + C compile, once per install) and with
    the module built (every process); numba's JIT dispatcher (the fallback) with its disk cache
    filled; numba's import alone; `gonio model` with a series and with a closed form. The machine is
    shared: CPU seconds are what the step costs (the C compiler's child process included), wall
    seconds include waiting."""
    import resource

    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = tempfile.mkdtemp()
    py = sys.executable
    code = ("import time, sys; c0 = time.process_time(); t0 = time.perf_counter(); "
            "import analysis.models as m; "
            "t1 = time.perf_counter(); c1 = time.process_time(); nb = 'numba' in sys.modules; "
            "m.gaussian_series([1.0, 50.0], [1.0, 3.0]); t2 = time.perf_counter(); c2 = time.process_time(); "
            "m.gaussian_series([2.0, 60.0], [1.0, 3.0]); t3 = time.perf_counter(); "
            "print(t1 - t0, c1 - c0, t2 - t1, c2 - c1, t3 - t2, int(nb), int('numba' in sys.modules))")
    jit = ("import time; import numpy as np; from analysis.models import bk_series as b; "
           "tabs, gh, rules = b._tables(); t0 = time.perf_counter(); c0 = time.process_time(); "
           "import numba; t1 = time.perf_counter(); c1 = time.process_time(); "
           "from analysis.models.bk_series_kernel import series_kernel as k; "
           "g = np.array([1.0, 50.0]); out = np.empty((3, 2)); "
           "k(True, g, g.copy(), 1e-15, False, tabs, gh, rules['tight'], out, np.empty(2, np.int64), "
           "np.empty(2, np.bool_)); t2 = time.perf_counter(); c2 = time.process_time(); "
           "print(t1 - t0, c1 - c0, t2 - t1, c2 - c1)")
    out: dict[str, tuple[float, float]] = {}

    def child(args: list[str]) -> tuple[str, float, float]:
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        r = subprocess.run(args, capture_output=True, text=True, env=env, cwd=ROOT, check=True)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.stdout, wall, (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)

    for key in ("cold_cache", "warm_cache"):
        stdout, wall, cpu = child([py, "-c", code])
        wi, ci, wf, cf, ws, nb, nb_after = (float(v) for v in stdout.split())
        # the build runs the C compiler in a child of the child: there, the process tree's CPU after
        # the import (interpreter start-up and the second call included, ~0.05 s)
        out[key] = (wf, cpu - ci if key == "cold_cache" else cf)
        out["import"] = (wi, ci)
        out["second"] = (ws, ws)
        out["numba_at_import"] = (nb, nb)
        out[f"numba_after_{key}"] = (nb_after, nb_after)
    for _ in range(2):  # the first run fills numba's JIT cache
        stdout, _, _ = child([py, "-c", jit])
    wn, cn, wj, cj = (float(v) for v in stdout.split())
    out["numba_import"] = (wn, cn)
    out["jit_warm"] = (wj, cj)
    from analysis.models.bk_series_compiled import module_path

    env_path = Path(env["NUMBA_CACHE_DIR"])
    aot = env_path / module_path().name
    out["module_mb"] = ((aot.stat().st_size / 1e6) if aot.exists() else float("nan"),) * 2
    gonio = Path(py).with_name("gonio")
    for key, args in (("gonio_series", ["vh-series", "--param", "sigma=0.5", "T=2"]),
                      ("gonio_closed", ["vh-rough", "--param", "slope=0.3"])):
        best = (np.inf, np.inf)
        for _ in range(2):
            _, wall, cpu = child([str(gonio), "model", *args])
            best = min(best, (wall, cpu), key=lambda x: x[1])
        out[key] = best
    return out


def main() -> tuple[str, list[dict]]:
    import mpmath as mp
    from series_reference import series_mp

    from analysis.models.bk_series import exponential_series, gaussian_series

    base, why = _baseline_module()
    rng = np.random.default_rng(2026)
    gm, qm = mixed_sample(rng, N_REF)
    ge, qe = engine_sample(rng, N_REF)
    # extremes: g -> 0 (Eq. 3), g = 1e8, vxy = 0 (Ei identity), grazing theta = 85 deg, q only
    gx = np.array([1e-8, 1e-8, 1e8, 1e8, 3.0, 40.0, 0.0])
    qx = np.array([0.0, 30.0, 0.0, 3e4, 0.0, 400.0, 5.0])
    g_ref = np.concatenate([gm, ge, gx])
    q_ref = np.concatenate([qm, qe, qx])
    g_ref, q_ref = g_ref[g_ref > 0], q_ref[g_ref > 0]
    t0 = time.perf_counter()
    ref_log = {kind: np.array([float(mp.log(series_mp(kind, float(a), float(b))))
                               for a, b in zip(g_ref, q_ref, strict=True)]) for kind in ("gauss", "exp")}
    t_ref = time.perf_counter() - t0
    funcs = {"gauss": gaussian_series, "exp": exponential_series}
    gd, qd = mixed_sample(np.random.default_rng(1), N_DENSE)
    ged, qed = engine_sample(np.random.default_rng(2), N_DENSE)
    dense_g, dense_q = np.concatenate([gd, ged]), np.concatenate([qd, qed])
    dense_ref = {k: base.__dict__[f.__name__](dense_g, dense_q, 1e-15).log_value for k, f in funcs.items()} \
        if base else None
    base_err = {k: float(_err(base.__dict__[f.__name__](g_ref, q_ref, 1e-15).log_value, ref_log[k]).max())
                for k, f in funcs.items()} if base else {}

    rows = []  # (kind, tol, err_mp, err_dense, expeq, rate, mean_n, quad share)
    for kind, fn in funcs.items():
        for tol in TOLS if kind == "gauss" else (1e-6, 1e-10, 1e-15):
            r = fn(g_ref, q_ref, tol)
            e_mp = float(_err(r.log_value, ref_log[kind]).max())
            rd = fn(dense_g, dense_q, tol)
            e_d = float(_err(rd.log_value, dense_ref[kind]).max()) if base else float("nan")
            assert np.all(np.isfinite(rd.log_value) | (rd.value == 0))
            rs = fn(gd, qd, tol)
            rows.append([kind, tol, e_mp, e_d, np.nan, np.nan, float(rs.n_terms.mean()),
                         float(rs.quadrature.mean()), (fn, gd, qd, tol)])
    base_rows = []
    if base:
        for tol in (1e-6, 1e-10, 1e-15):
            r = base.gaussian_series(g_ref, q_ref, tol)
            base_rows.append([tol, float(_err(r.log_value, ref_log["gauss"]).max()), np.nan, np.nan,
                              (base.gaussian_series, gd, qd, tol)])
    prev, why_prev = _jit_gaussian(KERNEL_COMMIT)
    now_jit, _ = _jit_gaussian(None)
    prev_rows = []  # (tol, err vs mpmath before, now: exp-eq, ns; before: exp-eq, ns)
    if prev and now_jit:
        for tol in (1e-10, 1e-15):
            e_prev = float(_err(prev(g_ref, q_ref, tol)[0][0], ref_log["gauss"]).max())
            prev_rows.append([tol, e_prev, np.nan, np.nan, np.nan, np.nan, (now_jit, gd, qd, tol),
                              (prev, gd, qd, tol)])
    gs, qs = sandpaper_sample(np.random.default_rng(3), N_DENSE)
    sand = []
    for tol in (1e-10, 1e-15):
        r = gaussian_series(gs, qs, tol)
        sand.append([tol, np.nan, np.nan, float(r.n_terms.mean()), float(r.quadrature.mean()),
                     (gaussian_series, gs, qs, tol)])
    # every timing on 20000 points in one round robin, np.exp's best over all of it the denominator
    calls = [r[-1] for r in rows] + [r[-1] for r in base_rows] + [c for r in prev_rows for c in r[-2:]] \
        + [r[-1] for r in sand]
    best, best_e = _round_robin(calls)
    it = iter(best)
    for r in rows:
        t = next(it)
        r[4:6] = [t / best_e, gd.size / t]
    for r in base_rows:
        t = next(it)
        r[2:4] = [t / best_e, gd.size / t]
    for r in prev_rows:
        t_now, t_prev = next(it), next(it)
        r[2:6] = [t_now / best_e, t_now / gd.size * 1e9, t_prev / best_e, t_prev / gd.size * 1e9]
    for r in sand:
        t = next(it)
        r[1:3] = [t / best_e, gs.size / t]
    rows = [tuple(r[:8]) for r in rows]
    base_rows = [tuple(r[:4]) for r in base_rows]
    prev_rows = [tuple(r[:6]) for r in prev_rows]
    sand = [tuple(r[:5]) for r in sand]
    by_size = []
    for n in SIZES:
        if n == gd.size:  # the round robin's (the headline's) figures: the same calls
            new = next(r[4:6] for r in rows if r[0] == "gauss" and r[1] == TARGET_TOL)
            old = next(r[2:4] for r in base_rows if r[0] == TARGET_TOL) if base else (float("nan"),) * 2
            by_size.append((n, new, old))
            continue
        g_n, q_n = gd[:n].copy(), qd[:n].copy()
        new = exp_equivalents(gaussian_series, g_n, q_n, TARGET_TOL)
        old = exp_equivalents(base.gaussian_series, g_n, q_n, TARGET_TOL) if base else (float("nan"),) * 2
        by_size.append((n, new, old))
    rt = gaussian_series(gd, qd, TARGET_TOL)
    lg_ = np.log(gd)
    first = lg_ - np.log(4.0) + 0.125 * qd * qd <= 0.0  # t_2 <= t_1: terms decrease from m = 1
    classes = []
    sels = (("terms decreasing from m = 1 (exact walk from 1)", first),
            ("peak inside, exact or strided walk", ~first & ~rt.quadrature), ("Gauss-Hermite", rt.quadrature))
    for name, sel in sels:  # each class in turn, 11 rounds (the np.exp of _round_robin unused here)
        best_c, _ = _round_robin([(gaussian_series, gd[sel].copy(), qd[sel].copy(), TARGET_TOL)], rounds=1)
        classes.append([name, int(sel.sum()), best_c[0] / sel.sum() * 1e9, float(rt.n_terms[sel].mean())])
    for _ in range(10):
        for c, (_, sel) in zip(classes, sels, strict=True):
            t0 = time.process_time()
            gaussian_series(gd[sel], qd[sel], TARGET_TOL)
            c[2] = min(c[2], (time.process_time() - t0) / sel.sum() * 1e9)
    widths = _peak_widths(gd, qd, rt, prev)
    near = _near_cut(prev, now_jit) if prev and now_jit else []
    cold = _cold_start()
    at_target = next(r for r in rows if r[0] == "gauss" and r[1] == TARGET_TOL)
    met = at_target[4] <= TARGET_EXP_EQ and at_target[2] <= TARGET_TOL
    _plot(rows, base_rows, by_size, met)

    out = [
        "## B-K series: work-precision, before and after (`bench/bench_series.py`)",
        "",
        "The full series e^-g sum g^m/(m! m) exp(-vxy^2 T^2/4m) (Eq. 1) and its exponential-correlation "
        "variant, evaluated by `analysis.models.gaussian_series` / `exponential_series` (compiled numba "
        "kernel, `analysis/models/bk_series_kernel.py`). **Metric**: np.exp-equivalents per point = CPU "
        "time of one call on N points / CPU time of one `np.exp` on N floats, the best of each over 15 "
        "rounds that visit every 20000-point measurement of this page in turn (np.exp's best over all "
        "of them). The machine is shared by several jobs, so absolute rates are "
        "upper bounds on the time. np.exp (vector throughput) slows down more than the kernel when the "
        "machine is busy (~5.3 ns per element quiet, 8.5-10.5 busy), so the median of the rounds' ratios "
        "moved with the load (the previous revision's run: 39 in this headline, 54 in its before/after "
        "table); the best times are the quiet machine's, the stricter ratio.",
        "",
        "**Samples**: *mixed* (the issue's: sigma 1e-3-20 um and sigma/T 0.03-5 log-uniform, lambda "
        "0.4-0.8 um, theta 0-85 deg, co-located) and *engine* (g log-uniform 1e-8..1e8, vxy T from "
        "negligible to dominant). Error vs mpmath (30 digits, "
        f"{g_ref.size} points of both samples and the extremes g = 1e-8, 1e8, vxy = 0; {t_ref:.0f} s) and, "
        f"densely, vs the previous engine at tol 1e-15 on {dense_g.size} points (that engine's own max "
        f"error vs mpmath in this run: {base_err.get('gauss', float('nan')):.1e} gauss, "
        f"{base_err.get('exp', float('nan')):.1e} exp). Error = |ln S - ln S_ref| (relative error of S); "
        "where S underflows a double it is divided by |ln S_ref|.",
        "",
        f"**Target** (issue 10, item 4): <= {TARGET_EXP_EQ:.0f} np.exp-equivalents per point on the mixed "
        f"sample at tol {TARGET_TOL:.0e} with error <= {TARGET_TOL:.0e}. This run: "
        f"{at_target[4]:.0f} exp-equivalents, error {at_target[2]:.1e} vs mpmath, {at_target[3]:.1e} dense: "
        f"**{'met' if met else 'not met'}**.",
        "",
        f"Throughput on {gd.size} mixed points:",
        "",
        "| kind | requested tol | max error vs mpmath | max error, dense | np.exp-equivalents / point | "
        "evaluations/s | mean terms or nodes | Gauss-Hermite share |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind, tol, e_mp, e_d, eq, rate, mn, qs in rows:
        out.append(f"| {kind} | {tol:.0e} | {e_mp:.1e} | {e_d:.1e} | {eq:.0f} | {rate:.3g} | {mn:.1f} "
                   f"| {qs:.0%} |")
    for tol, e_mp, eq, rate in base_rows:
        out.append(f"| gauss, previous engine (baseline) | {tol:.0e} | {e_mp:.1e} | – | {eq:.0f} "
                   f"| {rate:.3g} "
                   "| – | – |")
    if not base:
        out.append(f"| baseline | {why} | | | | | | |")
    out += [
        "",
        f"Before and after this revision's kernel changes: the kernel of commit {KERNEL_COMMIT[:7]} and the "
        "working tree's, both in their JIT form (compiled alike), on the same tables and the same "
        f"{gd.size} mixed points, gauss; best times of 15 rounds that visit every 20000-point "
        "measurement of this page in turn (np.exp's best over all of them the denominator).",
        "",
        "| requested tol | max error vs mpmath, before | np.exp-equivalents / point, before | now | "
        "CPU ns / point, before | now | change of CPU time |",
        "|---|---|---|---|---|---|---|",
    ]
    for tol, e_prev, now_eq, now_ns, prev_eq, prev_ns in prev_rows:
        out.append(f"| {tol:.0e} | {e_prev:.1e} | {prev_eq:.0f} | {now_eq:.0f} | {prev_ns:.0f} "
                   f"| {now_ns:.0f} | {now_ns / prev_ns - 1:+.0%} |")
    if not prev:
        out.append(f"| {why_prev} | | | | | | |")
    total = sum(c[1] * c[2] for c in classes)
    out += [
        "",
        f"Where the time goes (gauss, tol {TARGET_TOL:.0e}, the {gd.size} mixed points by method; each "
        "class timed alone, best CPU time of 11 rounds visiting the classes in turn):",
        "",
        "| method | points | CPU ns / point | mean terms or nodes | share of the time |",
        "|---|---|---|---|---|",
    ]
    for name, n_, ns, mn in classes:
        out.append(f"| {name} | {n_} | {ns:.0f} | {mn:.1f} | {n_ * ns / total:.0%} |")
    out += [
        "",
        f"The peak class by width w = (-l'')^-1/2 at the peak (gauss, tol {TARGET_TOL:.0e}, the same "
        f"points): terms per point with the kernel of {KERNEL_COMMIT[:7]} and now. The stride-h sum "
        "differs from S by sum_k T(2 pi k/h), T the Fourier sum of the terms; the last columns measure "
        "|T|/S at pi and 2 pi/3 (strides 2 and 3) at the median-g point of each row below w = 5, every "
        "term in double precision: where they exceed the tolerance, no stride can meet it and the peak "
        "is summed term by term.",
        "",
        "| w | points | median g | terms before | terms now | share of all terms now | typical (g, q) "
        "| abs T/S at pi, 2 pi/3 there |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for lo, hi, n_, gmed, before, now, share, typ, tpi in widths:
        out.append(f"| {lo:g}-{hi:g} | {n_} | {gmed:.3g} | {before:.1f} | {now:.1f} | {share:.0%} | {typ} "
                   f"| {tpi} |")
    out += [
        "",
        f"The proven stride rule's region (gauss, g 30-90, q = sqrt(g) 10^[-2, 0], {N_DENSE} random "
        f"points; kernel of {KERNEL_COMMIT[:7]} and now, JIT): mean terms, the largest reported bound "
        "and the largest error against the sum of every integer term in double precision (~1e-14 of "
        "rounding), both in units of tol, and CPU ns per point (best of 3 alternating rounds).",
        "",
        "| tol | terms before | now | max bound / tol, before | now | max error / tol, before | now "
        "| CPU ns / point, before | now |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for tol, pb, pn in near:
        out.append(f"| {tol:.0e} | {pb[0]:.1f} | {pn[0]:.1f} | {pb[1]:.3f} | {pn[1]:.3f} | {pb[2]:.3f} "
                   f"| {pn[2]:.3f} | {pb[3]:.0f} | {pn[3]:.0f} |")
    out += [
        "",
        f"The demo's fit regime (sandpaper, very rough: sigma 0.3-30 um, sigma/T 0.1-3, lambda 0.4 um, "
        f"theta 0-90 deg in 5 deg steps; {gs.size} points; fits use tol 1e-15):",
        "",
        "| tol | np.exp-equivalents / point | CPU ns / point | mean terms or nodes | Gauss-Hermite share |",
        "|---|---|---|---|---|",
    ]
    for tol, eq, rate, mn, qs_ in sand:
        out.append(f"| {tol:.0e} | {eq:.0f} | {1e9 / rate:.0f} | {mn:.1f} | {qs_:.0%} |")
    out += [
        "",
        f"By call size (gauss, tol {TARGET_TOL:.0e}, mixed sample; a fit evaluates 18 angles per call). "
        "The ratio is lower at 18 points only because np.exp on 18 floats costs several times more per "
        "element (its call overhead) than on 20000: per point the series itself is dearer in small "
        "calls (the absolute columns).",
        "",
        "| points per call | exp-equivalents / point, now | CPU ns / point, now | CPU ns / element of "
        "np.exp | exp-equivalents / point, previous | evaluations/s, previous |",
        "|---|---|---|---|---|---|",
    ]
    for n, (eq, rate), (beq, brate) in by_size:
        out.append(f"| {n} | {eq:.0f} | {1e9 / rate:.0f} | {EXP_TIME[n] * 1e9:.1f} | {beq:.0f} "
                   f"| {brate:.3g} |")
    out += [
        "",
        "Cold start (fresh interpreters). The kernel is an extension module compiled ahead of time "
        "(`analysis/models/bk_series_compiled.py`: numba.pycc, built once per installation into numba's "
        "cache folder, loaded without numba); numba's JIT dispatcher is the fallback where it cannot be "
        "built. `import analysis.models` imports numba: "
        f"{'yes' if cold['numba_at_import'][0] else 'no'}; a series call with the module built imports "
        f"numba: {'yes' if cold['numba_after_warm_cache'][0] else 'no'}. Module size "
        f"{cold['module_mb'][0]:.2f} MB.",
        "",
        "| step | wall s | CPU s |",
        "|---|---|---|",
        f"| `import analysis.models` | {cold['import'][0]:.2f} | {cold['import'][1]:.2f} |",
        "| first series call, empty cache folder (numba import + compile + C compile of the module, once "
        f"per install) | {cold['cold_cache'][0]:.2f} | {cold['cold_cache'][1]:.2f} |",
        "| first series call, module built (load it + tables, every process) | "
        f"{cold['warm_cache'][0]:.3f} | {cold['warm_cache'][1]:.3f} |",
        f"| second call | {cold['second'][0]:.5f} | – |",
        f"| for comparison: `import numba` alone | {cold['numba_import'][0]:.2f} "
        f"| {cold['numba_import'][1]:.2f} |",
        "| for comparison: numba JIT dispatcher, first call with its disk cache filled (after numba's "
        f"import; the fallback, and every process before this change) | {cold['jit_warm'][0]:.2f} "
        f"| {cold['jit_warm'][1]:.2f} |",
        f"| `gonio model vh-series` (whole command, module built) | {cold['gonio_series'][0]:.2f} "
        f"| {cold['gonio_series'][1]:.2f} |",
        f"| `gonio model vh-rough` (no series) | {cold['gonio_closed'][0]:.2f} "
        f"| {cold['gonio_closed'][1]:.2f} |",
        "",
        "Method: per point, the cheapest exact representation. Terms that decrease from m = 1, or a "
        "narrow peak: the integer terms summed outward from the peak in blocks of 16 (their exponents "
        "relative to the start from a double-double ln m! table, one vectorised exp per block: "
        "`analysis/models/vexp.py`, as pip's llvmlite has no SVML and libm's exp is a scalar call) until "
        "a geometric bound of each tail (the terms are log-concave), tested once per block, is below "
        "tol/2; the terms a block sums past the stopping point are counted. A wide peak below m ~ 4096: "
        "the same walk with a stride h > 1 (each tail to 3/8 tol and the aliasing to tol/4, so the bound "
        "is <= tol; trapezoidal rule on integer nodes; aliasing bounded "
        "through the Poisson characteristic "
        "function exp(-w^2 (1 - cos 2 pi/h)) with margins; where m = 1 is too near the peak for that, a "
        "proven bound of the aliasing from the Laplace form of h(m), which holds with the cut at m = 1, "
        "checked against each walk's own sum). Beyond: Gauss-Hermite on the real summand "
        "in Loader's deviance form, nodes from the calibrated skewness table. Calls of 256 points or more "
        "are evaluated grouped by ln g (counting sort) so that neighbouring points take the same branches. "
        "See `bench/series.png`.",
    ]
    import figures

    fit_size = next(new for n, new, _ in by_size if n == min(SIZES))
    figs = [
        figures.figure(
            f"B-K series cost, mixed sample, tol {TARGET_TOL:.0e}", at_target[4], "np.exp-equivalents/point",
            f"CPU time of one gaussian_series call on {gd.size} mixed-regime points / CPU time of one "
            "np.exp on as many floats (best of each over 15 rounds in turn)", f"<= {TARGET_EXP_EQ:.0f}",
            met),
        figures.figure(
            f"B-K series max error vs mpmath, tol {TARGET_TOL:.0e}", at_target[2], "",
            f"max |ln S - ln S_ref| over {g_ref.size} points (mixed, engine and extreme samples; "
            "mpmath 30 digits)", f"<= {TARGET_TOL:.0e}", at_target[2] <= TARGET_TOL),
        figures.figure(
            f"B-K series cost at {min(SIZES)} points per call (a fit's size)", fit_size[0],
            "np.exp-equivalents/point", "the same ratio for calls of the size a fit makes",
            f"<= {TARGET_EXP_EQ:.0f}", fit_size[0] <= TARGET_EXP_EQ),
        figures.figure(
            "B-K series cost in the demo's fit regime, tol 1e-15", 1e9 / sand[1][2], "ns CPU/point",
            f"gaussian_series on {gs.size} sandpaper-like points (sigma 0.3-30 um, lambda 0.4 um, "
            "19 angles)"),
        figures.figure(
            "B-K series, first call with an empty cache folder", cold["cold_cache"][1], "s CPU",
            "build of the ahead-of-time module (numba import + compile + C compile), once per install"),
        figures.figure(
            "B-K series, first call with the module built", cold["warm_cache"][1], "s CPU",
            "load of the compiled module + tables, paid by every process that evaluates a series "
            f"(numba's JIT path: {cold['numba_import'][1] + cold['jit_warm'][1]:.2f} s)"),
    ]
    return "\n".join(out), figs


def _plot(rows, base_rows, by_size, met: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    g_rows = [r for r in rows if r[0] == "gauss"]
    a1.loglog([max(r[2], 1e-17) for r in g_rows], [r[4] for r in g_rows], "o-", label="compiled kernel (now)")
    for r in g_rows:
        a1.annotate(f"tol {r[1]:.0e}", (max(r[2], 1e-17), r[4]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7)
    if base_rows:
        a1.loglog([max(r[1], 1e-17) for r in base_rows], [r[2] for r in base_rows], "s--", color="C3",
                  label="previous numpy engine")
    a1.axhline(TARGET_EXP_EQ, color="k", lw=0.8, ls=":")
    a1.axvline(TARGET_TOL, color="k", lw=0.8, ls=":")
    a1.set_xlabel("max relative error vs mpmath")
    a1.set_ylabel("np.exp-equivalents per point (20000 mixed points)")
    verdict = "met" if met else "not met"
    a1.set_title(f"work-precision (target {TARGET_EXP_EQ:.0f} at {TARGET_TOL:.0e}: {verdict} in this run)",
                 fontsize=9)
    a1.legend(fontsize=8)
    n = [s[0] for s in by_size]
    a2.loglog(n, [s[1][0] for s in by_size], "o-", label="now")
    a2.loglog(n, [s[2][0] for s in by_size], "s--", color="C3", label="previous")
    a2.axhline(TARGET_EXP_EQ, color="k", lw=0.8, ls=":")
    a2.set_xlabel("points per call")
    a2.set_ylabel(f"np.exp-equivalents per point (tol {TARGET_TOL:.0e})")
    a2.set_title("cost by call size (a fit: 18 points)", fontsize=9)
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "series.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    import figures

    result = main()
    figures.save("series", result, HERE / "results")
    print(result[0])
