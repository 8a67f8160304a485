"""Per-pixel roughness maps: our vectorised solvers (row strips on a thread pool) against a Python loop of
`scipy.optimize.curve_fit` over pixels, on the same pixels.

Inputs: a 2-megapixel (1414 x 1414) sample region already in sample coordinates, 19 angles
0..90 deg in 5 deg steps (90 deg is edge-on and unusable: the models vanish there, so 18 angles
are fitted), a smooth spatial slope pattern m(u, v) in [0.35, 0.85] (and n(u, v) in [1.35, 1.9]
for fresnel-rough), intensities from `analysis.models.evaluate` with shot noise at 5e4 e- at 0 deg.
Ours: `analysis.maps.roughness_map(..., registered=True)` (row strips of ~256 x 256 pixels on a
thread pool of one thread per core), both models on the full 2 MP.
Baseline: per-pixel `curve_fit` on the same weighted log objective (the same angles, weights
w = Î²/V(Î) and log-bias correction as ours, from the map's noise model and smoothed stack;
trust-region reflective with the same bounds for fresnel-rough, started at m = 0.5, n = 1.5),
timed on a random subsample and extrapolated to all pixels.
A second table: the bias that the noise-model weights remove, on a sandpaper-like stack with read
noise (12000 e- at 0 deg, 3 e- read noise, m = 0.63, n = 1.5, n free), against the previous
weights (w = I, non-positive entries dropped, every angle kept), measured in the same run.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402

SIDE = 1414
MULTISTART_N = (1.2, 1.5, 2.2)  # starts in n of the curve_fit reference (m starts at 0.5)
AGREE_SIGMA = 1e-2  # "same answer": |m_ours - m_ref| < 1e-2 sigma_m (the fit tolerance's scale)
ANGLES = np.arange(0.0, 91.0, 5.0)
E0 = 5e4


def _machine() -> str:
    import dask

    return (
        f"Machine: {platform.machine()}, {len(os.sched_getaffinity(0))} cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}, dask {dask.__version__}; "
        f"load average at start {os.getloadavg()[0]:.1f} (other jobs share the cores: CPU time is given too)."
    )


def _truth(side: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:side, 0:side] / (side - 1.0)
    m = 0.6 + 0.25 * np.sin(2.0 * np.pi * u) * np.cos(np.pi * v)
    n = 1.62 + 0.27 * np.cos(2.0 * np.pi * v) * u
    return m, n


def _stack(model: str, m: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    from analysis.models import evaluate

    out = np.empty((ANGLES.size,) + m.shape, dtype=np.float32)
    ref = float(evaluate(model, 0.0, slope=0.6, **({"n": 1.62} if model != "vh-rough" else {})))
    for j, a in enumerate(ANGLES):
        params = {"slope": m} if model == "vh-rough" else {"slope": m, "n": n}
        lam = E0 / ref * np.asarray(evaluate(model, float(a), **params), dtype=np.float64)
        out[j] = rng.poisson(lam).astype(np.float32)
    return out


def _curve_fit_vh(theta, y, w, t, offset):
    from scipy.optimize import curve_fit

    def f(x, a, m):
        return a + offset - x / (4.0 * m * m)

    p0 = [float(y[0]), 0.5]
    popt, _ = curve_fit(f, t, y, p0=p0, sigma=1.0 / np.sqrt(w), bounds=([-np.inf, 0.01], [np.inf, 10.0]))
    return popt[1], np.nan


def _curve_fit_bk(theta, y, w, model):
    from scipy.optimize import curve_fit

    from analysis.models import evaluate

    def f(x, a, m, n):
        return a + np.log(np.asarray(evaluate(model, x, slope=m, n=n), dtype=np.float64))

    best = None
    for n0 in MULTISTART_N:  # chi^2(n) can have two basins: the reference starts in each
        p0 = [float(y[0]), 0.5, n0]
        popt, _ = curve_fit(
            f, theta, y, p0=p0, sigma=1.0 / np.sqrt(w), bounds=([-np.inf, 0.01, 1.0001], [np.inf, 10.0, 3.0])
        )
        c = float(np.sum(w * (y - f(theta, *popt)) ** 2))
        if best is None or c < best[2]:
            best = (popt[1], popt[2], c)
    return best


def _objective(stack: np.ndarray, design, res, idx: np.ndarray) -> tuple[np.ndarray, ...]:
    """Our per-entry objective at the pixels idx: fitted angles (bool over ANGLES), y = ln I +
    V/(2 Î²) and w = Î²/V(Î) (0 = left out), both (J_fit, len(idx)), from the map's summary
    (noise model, fitted angles) and the smoothed stack, as `roughness_map` computes them."""
    from analysis.maps.noise import NoiseModel, log_variance, smooth_stack

    fitted = np.isin(np.round(ANGLES, 6), np.round(res.summary["angles_deg"], 6)) & design.usable
    nm = res.summary["noise_model"]
    noise = NoiseModel(nm["floor_var"], nm["gain"])
    sm = smooth_stack(stack[fitted], nm["smooth_px"]).reshape(int(fitted.sum()), -1)[:, idx]
    vl = log_variance(noise, sm, res.summary["snr_min"])
    flat = stack[fitted].reshape(int(fitted.sum()), -1)[:, idx].astype(np.float64)
    ok = np.isfinite(vl) & (flat > 0)
    w = np.where(ok, 1.0 / np.where(ok, vl, 1.0), 0.0)
    w /= w.max(axis=0)
    y = np.log(np.where(ok, flat, 1.0)) + 0.5 * np.where(ok, vl, 0.0)
    return fitted, y, w


def _baseline(model: str, stack: np.ndarray, idx: np.ndarray, design, res) -> tuple[np.ndarray, ...]:
    keep, ys, ws = _objective(stack, design, res, idx)
    theta = ANGLES[keep]
    ms, ns, cs = [], [], []
    t0 = time.perf_counter()
    for k in range(idx.size):
        y, w = ys[:, k], ws[:, k]
        ok = w > 0
        if model == "vh-rough":
            m, n = _curve_fit_vh(theta[ok], y[ok], w[ok], design.t[keep][ok], design.offset[keep][ok])
            c = np.nan
        else:
            m, n, c = _curve_fit_bk(theta[ok], y[ok], w[ok], model)
        ms.append(m)
        ns.append(n)
        cs.append(c)
    return np.array(ms), np.array(ns), np.array(cs), (time.perf_counter() - t0) / idx.size


def _lstsq_vh(y: np.ndarray, w: np.ndarray, t: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The honest vh-rough baseline: ln I = a + offset - beta t is linear in (a, beta), so every
    pixel's weighted least squares is a 2x2 system, solved for all pixels at once
    (np.linalg.solve on a (P, 2, 2) stack). Returns m = 1 / (2 sqrt(beta)) (0 where beta <= 0)."""
    z = y - offset[:, None]
    s0, st, stt = w.sum(0), (w * t[:, None]).sum(0), (w * (t * t)[:, None]).sum(0)
    a_mat = np.stack([np.stack([s0, -st], -1), np.stack([-st, stt], -1)], -2)
    rhs = np.stack([(w * z).sum(0), -(w * t[:, None] * z).sum(0)], -1)
    sol = np.linalg.solve(a_mat, rhs[..., None])[..., 0]
    beta = sol[:, 1]
    return np.where(beta > 0, 0.5 / np.sqrt(np.where(beta > 0, beta, 1.0)), 0.0)


def _our_chi2(stack: np.ndarray, design, res, idx: np.ndarray) -> np.ndarray:
    """Our weighted log-domain chi^2 at the pixels idx, recomputed from the model itself."""
    from analysis.models import evaluate

    keep, y, w = _objective(stack, design, res, idx)
    m = res.slope.ravel()[idx].astype(np.float64)
    n = res.n.ravel()[idx].astype(np.float64)
    # the map stores float32 slope / n: re-optimise the free scale a exactly at those values
    lm = np.log(np.asarray(evaluate("fresnel-rough", ANGLES[keep][:, None], slope=m[None], n=n[None])))
    a = (w * (y - lm)).sum(axis=0) / w.sum(axis=0)
    return (w * (y - a - lm) ** 2).sum(axis=0)


FIGS: list[dict] = []


def main() -> tuple[str, list[dict]]:
    from analysis.maps import roughness_map
    from analysis.maps.design import build_design

    rng = np.random.default_rng(0)
    m_true, n_true = _truth(SIDE)
    lines = [
        "## Roughness maps (per-pixel fits)",
        "",
        _machine(),
        "",
        f"Inputs: {SIDE}x{SIDE} = {SIDE * SIDE / 1e6:.2f} MP sample region, {ANGLES.size} angles (0..90 deg; "
        "90 deg unusable, 18 fitted), shot noise at 5e4 e- at 0 deg, smooth m(u, v) in [0.35, 0.85] and "
        "n(u, v) in [1.35, 1.89]. Ours: `roughness_map(registered=True)`, row strips of ~256x256 "
        "pixels on a thread pool of one thread per core, "
        "both models on the full 2 MP (fresnel-rough: variable projection on n, a 28-node chi^2(n) scan, "
        "then exact Newton on the profile, both in compiled per-pixel kernels). "
        "Baselines measured in the same run, on the same weighted log objective (same angles, weights "
        "and log-bias correction, from the map's noise model and smoothed stack): vh-rough, linear in "
        "(a, 1/m^2), against a vectorised weighted linear least squares of every pixel at once "
        "(np.linalg.solve on a (P, 2, 2) stack, all pixels; its time excludes building y and w); "
        "fresnel-rough against a Python loop of multistart `scipy.optimize.curve_fit` per pixel "
        f"(trust-region reflective, starts n = {', '.join(f'{v:g}' for v in MULTISTART_N)}, the lowest "
        "chi^2 kept) on a random subsample, extrapolated to all pixels. Same answer: "
        f"|m_ours - m_ref| < {AGREE_SIGMA:g} sigma_m; the maximum is over every compared pixel.",
        "",
        "| model | ours wall [s] | ours CPU [s] | valid | median abs err m / sigma_m | baseline | "
        "baseline [s] (per pixel [ms]) | speed-up (wall) | same answer | max abs(m_ours - m_ref) / sigma_m |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    extra = []
    FIGS.clear()
    for model, n_sub in (("vh-rough", 0), ("fresnel-rough", 150)):
        stack = _stack(model, m_true, n_true, rng)
        frames = list(zip(ANGLES, stack, strict=True))
        roughness_map(frames[:3] + frames[6:9], model, registered=True)  # warm-up: imports, threads
        c0, t0 = time.process_time(), time.perf_counter()
        res = roughness_map(frames, model, registered=True, chunk=256)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        err = np.abs(res.slope - m_true)[res.valid] / res.slope_sigma[res.valid]
        design = build_design(model, ANGLES)
        if model == "vh-rough":
            idx = np.flatnonzero(res.valid.ravel())
            keep, ys, ws = _objective(stack, design, res, idx)
            t1 = time.perf_counter()
            m_ref = _lstsq_vh(ys, ws, design.t[keep], design.offset[keep])
            total = time.perf_counter() - t1
            per = total / idx.size
            base = "vectorised lstsq"
            del ys, ws
        else:
            idx = rng.choice(SIDE * SIDE, n_sub, replace=False)
            m_ref, n_cf, c_cf, per = _baseline(model, stack, idx, design, res)
            total = per * SIDE * SIDE
            base = "multistart curve_fit (extrapolated)"
        ours_m = res.slope.ravel()[idx].astype(np.float64)
        sig_m = res.slope_sigma.ravel()[idx].astype(np.float64)
        dm = np.abs(ours_m - m_ref) / sig_m
        agree = dm < AGREE_SIGMA
        lines.append(
            f"| {model} | {wall:.2f} | {cpu:.2f} | {res.valid.mean():.4f} | {np.median(err):.2f} | {base} | "
            f"{total:.2f} ({per * 1e3:.2g}) | {total / wall:.3g}x | {int(agree.sum())}/{idx.size} | "
            f"{np.max(dm):.1e} |"
        )
        FIGS.append(figure(
            f"{model} map, 2 MP x 19 angles, registered", wall, "s",
            "wall time of roughness_map on a 1414 x 1414 stack already in sample coordinates (no "
            "detection, no registration), thread pool", "< 5 s", wall < 5.0))
        FIGS.append(figure(
            f"{model} map against {base}", int(agree.sum()) / idx.size * 100.0, "% same answer",
            f"share of the compared pixels ({idx.size}) where |m_ours - m_ref| < {AGREE_SIGMA:g} sigma_m; "
            f"max difference over all of them {np.max(dm):.1e} sigma_m",
            "100 %", bool(agree.all())))
        FIGS.append(figure(
            f"{model} map speed-up against {base}", total / wall, "x",
            "baseline time over our wall time on the same pixels" + (
                " (baseline: the 2x2 solves alone)" if model == "vh-rough" else " (extrapolated)"),
            None if model == "vh-rough" else ">= 100x", None if model == "vh-rough" else total / wall >= 100))
        if model != "vh-rough":
            dn = np.abs(res.n.ravel()[idx] - n_cf) / res.n_sigma.ravel()[idx]
            c_ours = _our_chi2(stack, design, res, idx)
            gap = (c_ours - c_cf) / c_cf
            worse = int(np.count_nonzero(gap > 1e-6))
            lower = int(np.count_nonzero(gap[~agree] < 0))
            extra.append(
                f"- {model}: n against the multistart curve_fit: max {np.max(dn):.1e} sigma_n over all "
                f"{n_sub} pixels. chi^2 gap (ours - curve_fit) / curve_fit: max {gap.max():.1e}, "
                f"min {gap.min():.1e}; ours worse by > 1e-6 relative on {worse} pixels (our chi^2 "
                "recomputed from the float32 map values with `analysis.models.evaluate`). "
                f"On the {int((~agree).sum())} pixels where the answers differ, ours has the lower chi^2 on "
                f"{lower}. Median n error / sigma_n: "
                f"{np.median(np.abs(res.n - n_true)[res.valid] / res.n_sigma[res.valid]):.2f}; "
                f"pixels with a parameter on a bound: {res.summary['at_bound_fraction']:.3f}."
            )
        verdict = "met" if wall < 5.0 else "NOT met"
        extra.append(
            f"- {model}: target (2 MP < 5 s wall, registered stack) {verdict} in this run: {wall:.2f} s "
            f"wall, {cpu:.2f} s CPU (CPU / wall = {cpu / wall:.2f}: the share of the 2 cores this job got)."
        )
        extra.append(
            f"- {model}: summary median m = {res.summary['slope']['median']:.4f} (truth median "
            f"{np.median(m_true):.4f}); register {res.timings['register_s']:.2f} s, "
            f"fit {res.timings['fit_s']:.2f} s."
        )
        del stack, frames, res
    lines += ["", *extra, ""]
    lines += _camera_frames_table()
    lines += [""]
    lines += _bias_table(rng)
    lines += [""]
    lines += _tolerance_tables(m_true, n_true, rng)
    # interpolation error of the Fresnel table
    from analysis.models import evaluate

    d = build_design("fresnel-rough", ANGLES)
    nt = 1.0 + np.exp(rng.uniform(np.log(1e-4), np.log(2.0), 2000))
    lv, _ = d.table(nt)
    b0 = 0.25 / 4.0
    ex = np.log(np.asarray(evaluate("fresnel-rough", ANGLES[d.usable][:, None], slope=2.0, n=nt[None, :])))
    ex = ex + b0 * d.t[d.usable][:, None]
    ex -= ex[:1]
    lines += [
        "",
        f"Fresnel table (801 nodes uniform in ln(n - 1) on [1.0001, 3]): max abs interpolation error of "
        f"ln[1 - f]^2 over 2000 random n: {np.max(np.abs(lv[d.usable] - ex)):.1e}.",
        "",
        "Targets (issue 6): 2 MP over 19 angles in under 5 s on 2 cores; at least 100x faster than the "
        "per-pixel curve_fit loop with the same answers within the fit tolerance.",
    ]
    return "\n".join(lines), list(FIGS)


def _bias_table(rng: np.random.Generator, side: int = 256) -> list[str]:
    """Median slope and n of the per-pixel map on a uniform sandpaper-like stack with read noise:
    ours (noise-model weights, SNR cut) against the previous weights, both n free."""
    from analysis.maps import roughness_map
    from analysis.maps.design import build_design
    from analysis.maps.roughness_map import _restrict, fit_stack
    from analysis.models import evaluate

    out = [
        f"### Bias of the map median on a uniform stack with read noise ({side}x{side} px, n free)",
        "",
        "Truth: fresnel-rough m = 0.63, n = 1.5 (vh-rough: m = 0.63); 12000 e- at 0 deg (Poisson), "
        "3 e- Gaussian read noise, 19 angles 0..90 deg (at 75-85 deg the signal is ~1 e-). "
        "Previous: w = I, entries <= 0 dropped, every usable angle kept (`fit_stack` without a noise "
        "model; CPU: the solver alone). Ours: `roughness_map(registered=True)` (noise model from the data, "
        "SNR cut k = 5; CPU: the whole call, design, noise model and threads included).",
        "",
        "| model | weights | median m | (median m - 0.63) / 0.63 | median n | IQR m | angles fitted | "
        "CPU [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for model, truth in (("corrected-bk", {"slope": 0.63, "n": 1.5}), ("vh-rough", {"slope": 0.63})):
        sim_model = "fresnel-rough" if model == "corrected-bk" else model
        rel = np.asarray(evaluate(sim_model, ANGLES, **truth), dtype=float)
        lam = 12000.0 * rel / rel[0]
        stack = rng.poisson(lam[:, None, None] * np.ones((1, side, side))).astype(np.float64)
        stack = (stack + rng.normal(0.0, 3.0, stack.shape)).astype(np.float32)
        d = build_design(model, ANGLES)
        c0 = time.process_time()
        old = fit_stack(stack[d.usable].astype(np.float64), _restrict(d, d.usable))
        c_old = time.process_time() - c0
        ok = old[4] > 0.5
        c0 = time.process_time()
        res = roughness_map(list(zip(ANGLES, stack, strict=True)), model, registered=True)
        c_new = time.process_time() - c0
        rows = [
            ("previous (w = I)", old[0][ok], old[2][ok], int(d.usable.sum()), c_old),
            (
                "ours (noise model, SNR cut)",
                res.slope[res.valid],
                None if res.n is None else res.n[res.valid],
                len(res.summary["angles_deg"]),
                c_new,
            ),
        ]
        for label, m, n, nang, cpu in rows:
            q25, med, q75 = np.percentile(m, [25, 50, 75])
            nmed = "-" if n is None or model == "vh-rough" else f"{np.median(n):.3f}"
            out.append(
                f"| {model} | {label} | {med:.4f} | {(med - 0.63) / 0.63:+.2%} | {nmed} | {q75 - q25:.4f} | "
                f"{nang} | {cpu:.2f} |"
            )
        cut = ", ".join(f"{c['angle_deg']:g}" for c in res.summary["angles_cut"])
        nm = res.summary["noise_model"]
        out.append(
            f"| {model} | angles cut: {cut}; noise model floor sd {nm['floor_sd']:.2f} e- (truth 3), "
            f"gain {nm['gain']:.3f} e-/e- (truth 1); simulated estimator bias of the median "
            f"(summary `estimator_bias`): {res.summary['estimator_bias']['slope_rel']:+.2%} | | | | | | |"
        )
    out += [
        "",
        "The remaining -0.3 % of the n-free corrected-bk median is the per-pixel estimator's own: "
        "with n almost undetermined per pixel (sigma_n ~ 1) and bounded to [1.0001, 3], the median of "
        "per-pixel m sits that far below the truth also on exact-model data with Gaussian noise; "
        "with n held fixed the median is unbiased. map_summary.json `estimator_bias` gives that "
        "estimator bias, simulated from the region-mean fit and the measured noise model.",
    ]
    return out


def _tolerance_tables(m_true: np.ndarray, n_true: np.ndarray, rng: np.random.Generator) -> list[str]:
    """Newton tolerance and scan nodes of the fresnel-rough solver: error against a tight reference
    (xtol 1e-12, 200 scan nodes) and CPU time, on 16 384 noisy pixels."""
    from analysis.maps.design import build_design
    from analysis.maps.solve_corrected_bk import fit_corrected_bk
    from analysis.maps.solve_vh import slope_from_beta

    d = build_design("fresnel-rough", ANGLES)
    sub = _stack("fresnel-rough", m_true[:128, :128], n_true[:128, :128], rng)[d.usable].reshape(
        int(d.usable.sum()), -1
    )
    sub = sub.astype(np.float64)
    ok = sub > 0
    w = np.where(ok, sub, 0.0) / sub.max(axis=0)
    y = np.log(np.where(ok, sub, 1.0))
    t, table = d.t[d.usable], _sub_table(d)
    ref = fit_corrected_bk(y, w, t, table, xtol=1e-12, max_iter=100, k_coarse=200)
    m_ref, s_ref = slope_from_beta(ref.beta, ref.sigma_beta)

    def run(**kw: float) -> tuple[str, float]:
        c0 = time.process_time()
        f = fit_corrected_bk(y, w, t, table, **kw)
        dt = time.process_time() - c0
        m, _ = slope_from_beta(f.beta, f.sigma_beta)
        gap = (f.chi2 - ref.chi2) / ref.chi2
        return (
            f"{np.max(np.abs(m - m_ref) / s_ref):.1e} | {np.max(np.abs(f.n - ref.n) / ref.sigma_n):.1e} | "
            f"{gap.max():.1e} | {int(np.count_nonzero(np.abs(m - m_ref) > s_ref))} | "
            f"{np.mean(f.iterations):.2f} | {dt:.3f}"
        ), dt

    out = [
        "### Fit tolerance of the fresnel-rough solver "
        "(16 384 pixels; reference: xtol 1e-12, 200 scan nodes)",
        "",
        "| xtol (Newton step in ln(n - 1)) | scan nodes (k_coarse) | max abs(m - m_ref) / sigma_m | "
        "max abs(n - n_ref) / sigma_n | max chi^2 gap (rel.) | pixels off by > 1 sigma_m (other basin) | "
        "mean profile evaluations | CPU [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for xt in (1e-2, 1e-3, 1e-4, 1e-6, 1e-8):
        row, _ = run(xtol=xt)
        out.append(f"| {xt:.0e} | 24 | {row} |")
    for kc in (12, 16, 32):
        row, _ = run(k_coarse=kc)
        out.append(f"| 1e-04 | {kc} | {row} |")
    row, _ = run(compiled=False)
    out.append(f"| 1e-04 | 24, numpy path (the specification of the compiled kernels) | {row} |")
    out += ["", *_compile_latency()]
    return out


_COLD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
t0 = time.perf_counter()
from analysis.maps.design import build_design
from analysis.maps.solve_corrected_bk import fit_corrected_bk
a = np.arange(0.0, 90.0, 5.0)
d = build_design("fresnel-rough", a)
t1 = time.perf_counter()
y = np.log(np.asarray(__import__("analysis.models", fromlist=["evaluate"]).evaluate(
    "fresnel-rough", a[:, None], slope=np.full((1, 64), 0.6), n=np.full((1, 64), 1.5))))
fit_corrected_bk(y, np.ones_like(y), d.t, d.table)
print(time.perf_counter() - t1)
"""


def _compile_latency() -> list[str]:
    """First call of the compiled corrected-bk kernels in a fresh process: with an empty cache
    folder (`NUMBA_CACHE_DIR`: the ahead-of-time build) and with the modules that call wrote
    (loading them only)."""
    import subprocess
    import tempfile

    times = []
    with tempfile.TemporaryDirectory(prefix="bench-map-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for _ in range(2):
            proc = subprocess.run([sys.executable, "-c", _COLD, str(HERE.parent)], capture_output=True,
                                  text=True, check=True, env=env)
            times.append(float(proc.stdout.strip().splitlines()[-1]))
    return [
        "Compiled kernels (`analysis/maps/scan_kernel.py`, compiled ahead of time by "
        "`analysis/maps/kernels_compiled.py` with numba.pycc): first fit in a fresh process "
        f"{times[0]:.2f} s wall with an empty cache folder (the build, once per installation), "
        f"{times[1]:.2f} s with the modules it wrote (loading them, no numba import: what each "
        "`gonio analyze --map corrected-bk` pays), 64 pixels.",
    ]


def _sub_table(d):
    from analysis.maps.solve_corrected_bk import FresnelTable

    return FresnelTable(d.table.n_grid, d.table.values[:, d.usable])


def _camera_frames(model: str, params: dict, width: int, height: int, mm_per_px: float,
                   angles: np.ndarray = ANGLES) -> list[tuple[float, np.ndarray]]:
    """Simulated camera frames (sim.render + sim.sensor, sandpaper texture, 40 x 40 mm sample) as
    linear radiance, unregistered: what `gonio analyze --map` hands to roughness_map."""
    from sim.config import SceneConfig
    from sim.render import Renderer
    from sim.sensor import Sensor

    scene = SceneConfig.model_validate({
        "sample": {"width_mm": 40.0, "height_mm": 40.0, "albedo": 0.5},
        "material": {"model": model, "params": params},
        "texture": {"kind": "sandpaper", "contrast": 0.15, "scale_mm": 0.3},
        "geometry": {"mm_per_px": mm_per_px},
        "sensor": {"width": width, "height": height, "bit_depth": 12, "black_level": 64,
                   "full_well_e": 20000.0, "gain_e_per_dn": 5.0, "read_noise_e": 3.0},
        "light": {"electrons_per_s": 2.4e6, "background_e_per_s": 50.0},
    })
    renderer, sensor = Renderer(scene), Sensor(scene.sensor, 1)
    out = []
    for k, a in enumerate(angles):
        dn = sensor.expose(renderer.radiance(float(a)), 0.01, 1.0, k)
        out.append((float(a), ((dn.astype(np.float32) - 64.0) / (4095.0 - 64.0) / 0.01)))
    return out


def _camera_frames_table() -> list[str]:
    """Maps from unregistered 2 MP camera frames: detection and registration included."""
    from analysis.maps import roughness_map

    lines = [
        "### Maps from camera frames (detection and registration included), 2 MP x 19 angles",
        "",
        "Simulated 1632 x 1224 frames (sim.render + sim.sensor: 40 x 40 mm sandpaper sample at "
        "0.028 mm/px, about 1430 x 1224 px of sample at 0 deg, 12-bit, shot and read noise) as linear "
        "radiance, handed to `roughness_map(frames, model)` as `gonio analyze --map` does (decoding "
        "excluded): the sample detected in every frame, registered to sample coordinates, fitted.",
        "",
        "| model | wall [s] | CPU [s] | register [s] | fit [s] | valid | median m (truth) |",
        "|---|---|---|---|---|---|---|",
    ]
    for model, params in (("vh-rough", {"slope": 0.6}), ("fresnel-rough", {"slope": 0.63, "n": 1.5})):
        frames = _camera_frames(model, params, 1632, 1224, 0.028)
        c0, t0 = time.process_time(), time.perf_counter()
        res = roughness_map(frames, model)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        lines.append(
            f"| {model} | {wall:.2f} | {cpu:.2f} | {res.timings['register_s']:.2f} | "
            f"{res.timings['fit_s']:.2f} | {res.valid.mean():.4f} | {res.summary['slope']['median']:.4f} "
            f"({params['slope']}) |"
        )
        FIGS.append(figure(
            f"{model} map from 2 MP camera frames", wall, "s",
            "wall time of roughness_map on 19 unregistered simulated 1632 x 1224 frames: detection, "
            "registration, noise model, fit and summary (decoding excluded)", "< 5 s", wall < 5.0))
        del frames, res
    return lines


if __name__ == "__main__":
    result = main()
    save("map", result, HERE / "results")
    print(result[0])
