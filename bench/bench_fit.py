"""Fits: noise level -> error of the fitted slope against the truth -> time per fit, per model;
the cost of a prepared model and of `evaluate` against a bare numpy expression.

1. Fits. Data: the co-located curve of the model itself (0..85 deg in 5 deg steps), normalised,
   with Gaussian noise sd = rel * (0.15 + f), divided by the noisy 0 deg value, as
   `analysis.pipeline` hands it to the fits. For each model and noise level over several seeds:
   median |slope - truth| / truth, 95 % interval coverage, median time per fit. Baseline measured in
   the same run on the same data, interleaved seed by seed: `scipy.optimize.curve_fit` around
   `evaluate` (TRF inside the registry bounds, scale as a free parameter, the registry defaults as
   start, no profiling, no multi-start) — what a user writes in five lines. Target: >= 3x faster.
   Times are this process's CPU time (time.process_time): on a shared machine the wall time of a
   few-millisecond fit mostly measures the other processes.
2. Overhead. Every closed-form model on 18 co-located angles: the same closed form written as a
   bare numpy expression (trigonometry included, checked equal to `evaluate` to 1e-10), the
   `analysis.models.prepare` callable and `evaluate`, repeated at one geometry and at a geometry it
   has not seen (its memo cleared); best of 7 repeats. Targets: prepared <= 2x, evaluate <= 10x the
   bare expression. The fit baseline calls the same `evaluate`: a faster `evaluate` is a faster
   baseline.
The demo's analysis is timed by bench/bench_demo.py. `python bench/bench_fit.py --overhead` prints
table 2 alone (nothing saved).
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

ANGLES = np.arange(0.0, 86.0, 5.0)
CASES = [
    ("vh-rough", {"slope": 0.6}, {}, 10),
    ("corrected-bk", {"slope": 0.63, "n": 1.5}, {}, 10),
    ("vh-series", {"sigma": 0.08, "T": 0.4, "wavelength": 0.4}, {"wavelength": 0.4}, 4),
]
NOISE = (0.001, 0.01, 0.1)


def _data(model: str, truth: dict, rel: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from analysis.models import evaluate

    f = evaluate(model, ANGLES, **truth)
    f = f / f[0]
    sd = rel * (0.15 + f)
    r = f + np.random.default_rng(seed).normal(0.0, sd)
    return r / r[0], sd / r[0]


def _true_slope(truth: dict) -> float:
    return truth["slope"] if "slope" in truth else truth["sigma"] / truth["T"]


def _baseline(
    model: str, truth: dict, fixed: dict, y: np.ndarray, se: np.ndarray
) -> tuple[float | None, float, float]:
    """(slope, CPU seconds, chi^2 of its solution; inf where curve_fit failed)."""
    from scipy.optimize import curve_fit

    from analysis.models import REGISTRY, evaluate, resolve

    spec = resolve(model) if model not in REGISTRY else REGISTRY[model]
    free = [p for p in spec.params if p.name not in fixed]
    names = [p.name for p in free]
    p0 = [1.0] + [max(p.default, p.lower + 1e-3) for p in free]
    lb = [0.0] + [p.lower + 1e-9 * max(1.0, abs(p.lower)) for p in free]
    ub = [np.inf] + [p.upper for p in free]

    def f(theta: np.ndarray, s: float, *p: float) -> np.ndarray:
        return s * evaluate(model, theta, **fixed, **dict(zip(names, p, strict=True)))

    t0 = time.process_time()
    try:
        popt, _ = curve_fit(
            f, ANGLES, y, p0=p0, sigma=se, absolute_sigma=True, bounds=(lb, ub), max_nfev=4000
        )
        t = time.process_time() - t0
        vals = dict(zip(names, popt[1:], strict=True))
        slope = vals["slope"] if "slope" in vals else vals["sigma"] / vals["T"]
        chi2 = float(np.sum(((f(ANGLES, *popt) - y) / se) ** 2))
    except (RuntimeError, ValueError):
        t, slope, chi2 = time.process_time() - t0, None, np.inf
    return slope, t, chi2


_C = 0.55**2 / (4.0 * np.pi)  # the very-rough forms' constant lambda^2 / (4 pi), lambda = 0.55 um


def _fresnel_t(c: np.ndarray, s: np.ndarray, n: float) -> np.ndarray:
    ct = np.sqrt(n * n - s * s) / n
    rs = ((c - n * ct) / (c + n * ct)) ** 2
    rp = ((n * c - ct) / (n * c + ct)) ** 2
    return 1.0 - 0.5 * (rs + rp)


def _on_ab(sa: float) -> tuple[float, float]:
    s2 = np.radians(sa) ** 2
    return 1.0 - 0.5 * s2 / (s2 + 0.33), 0.45 * s2 / (s2 + 0.09)


def _bare(model: str, t_deg: np.ndarray) -> float | np.ndarray:
    """The co-located closed form of `model` as a user writes it (trig included), parameters fixed."""
    r = np.radians(t_deg)
    c, s = np.cos(r), np.sin(r)
    k = 2.0 * np.pi / 0.4
    if model == "lambert":
        return c
    if model == "oren-nayar":
        a, b = _on_ab(20.0)
        return a * c + b * s * s
    if model == "wolff":
        return c * _fresnel_t(c, s, 1.5) ** 2
    if model == "wolff-nayar-oren":
        a, b = _on_ab(20.0)
        return (a * c + b * s * s) * _fresnel_t(c, s, 1.5) ** 2
    if model.endswith("-slight"):
        sig, T = 0.05, 0.3
        e = np.exp(-(4.0 * k * k * sig * sig * c * c + k * k * T * T * s * s))
        if model == "bk-slight":
            return np.pi * T * T * (2.0 * k * sig / c) ** 2 * e
        if model == "vh-slight":
            return np.pi * T * T * 4.0 * k * k * sig * sig * c**3 * e
        return np.pi * T * T * _fresnel_t(c, s, 1.5) ** 2 * 4.0 * k * k * sig * sig * c**4 * e
    m = 0.6
    e = np.exp(-((s / c) ** 2) / (4.0 * m * m))
    if model == "bk-rough":
        return _C / (4.0 * m * m * c**6) * e
    if model == "vh-rough":
        return _C / (4.0 * m * m * c) * e
    return _C * _fresnel_t(c, s, 1.5) ** 2 / (4.0 * m * m) * e


_BARE_MODELS = (  # the closed forms `_bare` writes out
    "lambert", "oren-nayar", "wolff", "wolff-nayar-oren", "bk-slight", "vh-slight", "fresnel-slight",
    "bk-rough", "vh-rough", "fresnel-rough",
)
_BARE_PARAMS = {
    "oren-nayar": {"sigma_alpha": 20.0},
    "wolff": {"n": 1.5},
    "wolff-nayar-oren": {"sigma_alpha": 20.0, "n": 1.5},
    "bk-rough": {"slope": 0.6},
    "vh-rough": {"slope": 0.6},
    "fresnel-rough": {"slope": 0.6, "n": 1.5},
}


def _overhead() -> tuple[list[str], list[float], list[float], list[float]]:
    """Rows of the prepare/evaluate overhead table, the prepared/bare, evaluate/bare and
    evaluate-at-a-new-geometry/bare ratios."""
    import timeit

    from analysis.models import REGISTRY, evaluate, prepare, registry

    rows: list[str] = []
    cold_ratio: list[float] = []
    prep_ratio: list[float] = []
    eval_ratio: list[float] = []
    for name, spec in REGISTRY.items():
        if spec.form is None:
            continue  # the series are not closed forms
        if name not in _BARE_MODELS:
            continue  # e.g. the combined diffuse + lobe models: no bare expression written here
        params = _BARE_PARAMS.get(name, {"sigma": 0.05, "T": 0.3, "wavelength": 0.4, "n": 1.5})
        params = {k: v for k, v in params.items() if k in spec.param_names}
        want = evaluate(name, ANGLES, **params)
        assert np.allclose(_bare(name, ANGLES), want, rtol=1e-10, atol=0.0), name
        f = prepare(name, ANGLES)

        def best(fn: object, number: int = 2000) -> float:
            return min(timeit.repeat(fn, number=number, repeat=7)) / number  # type: ignore[arg-type]

        tb = best(lambda name=name: _bare(name, ANGLES))
        tp = best(lambda f=f, params=params: f(**params))
        te = best(lambda name=name, params=params: evaluate(name, ANGLES, **params), 500)

        def cold(name: str = name, params: dict = params) -> None:
            registry._BOUND_CACHE.clear()  # a geometry evaluate has not seen: check, trig, form built
            evaluate(name, ANGLES, **params)

        tc = best(cold, 500)
        prep_ratio.append(tp / tb)
        eval_ratio.append(te / tb)
        cold_ratio.append(tc / tb)
        rows.append(
            f"| {name} | {1e6 * tb:.1f} | {1e6 * tp:.1f} | {tp / tb:.2f} "
            f"({'met' if tp <= 2 * tb else 'MISSED'}) | {1e6 * te:.1f} | {te / tb:.1f} "
            f"({'met' if te <= 10 * tb else 'MISSED'}) | {1e6 * tc:.1f} | {tc / tb:.1f} "
            f"({'met' if tc <= 10 * tb else 'MISSED'}) |"
        )
    return rows, prep_ratio, eval_ratio, cold_ratio


def main() -> tuple[str, list[dict]]:
    """The Markdown section and its figures (bench/figures.py)."""
    import warnings

    from analysis.fitting import fit_model

    rows = []
    speedups: dict[str, list[float]] = {}
    worse_seeds: dict[str, int] = {}
    t_all = time.perf_counter()
    for model, truth, fixed, seeds in CASES:
        m_true = _true_slope(truth)
        for rel in NOISE:
            errs, hits, times, b_errs, b_times, b_fail, worse = [], 0, [], [], [], 0, 0
            for seed in range(seeds):
                y, se = _data(model, truth, rel, seed)
                t0 = time.process_time()
                fit = fit_model(model, y, se, ANGLES, fixed=fixed)
                times.append(time.process_time() - t0)
                p = fit.params.get("slope")
                if p is not None:
                    errs.append(abs(p.value - m_true) / m_true)
                    hits += p.ci95 is not None and p.ci95[0] <= m_true <= p.ci95[1]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    bs, bt, bchi2 = _baseline(model, truth, fixed, y, se)
                worse += fit.chi2 > bchi2 * (1.0 + 1e-6)  # the fit's accuracy: its objective
                b_times.append(bt)
                if bs is None or not np.isfinite(bs) or abs(bs - m_true) > 0.5 * m_true:
                    b_fail += 1
                else:
                    b_errs.append(abs(bs - m_true) / m_true)
            speedup = float(np.median(b_times) / np.median(times))
            speedups.setdefault(model, []).append(speedup)
            worse_seeds[model] = worse_seeds.get(model, 0) + worse
            rows.append(
                f"| {model} | {rel:g} | {seeds} | {np.median(errs):.2e} | {hits}/{seeds} | "
                f"{1e3 * np.median(times):.1f} | "
                f"{(f'{np.median(b_errs):.2e}' if b_errs else '–')} | {b_fail}/{seeds} | "
                f"{1e3 * np.median(b_times):.1f} | {worse}/{seeds} | "
                f"{speedup:.1f} ({'met' if speedup >= 3 and worse == 0 else 'MISSED'}) |"
            )
    overhead, prep_ratio, eval_ratio, cold_ratio = _overhead()
    wall = time.perf_counter() - t_all
    cores = len(__import__("os").sched_getaffinity(0))
    load = __import__("os").getloadavg()[0]
    head = [
        "## Fits: noise -> slope error -> time per fit",
        "",
        f"Machine: {platform.machine()}, {cores} cores, Python {platform.python_version()}, load average "
        f"{load:.1f} at the end (a shared machine: every time is an upper bound; the speed-ups compare runs "
        "interleaved on the same data; the fit times are CPU times of this process); the whole benchmark "
        f"took {wall:.1f} s. Data: the model's own "
        "co-located curve at 0..85 deg (18 angles), noise sd = rel x (0.15 + f), normalised by the noisy "
        "0 deg value. `analysis.fitting.fit_model`: registry bounds, log-space positive parameters, the "
        "scale profiled out, one batched model call per Levenberg-Marquardt iteration for all starts "
        "(vh-series, a registry entry with a compiled form: the start grid's chi^2 and each of the fit's "
        "three Levenberg-Marquardt runs are one call each of the compiled solver, "
        "analysis/fitting/compiled.py, the same steps; "
        "the start grid costs a B-K series summed to 1e-6: it only ranks the starts; "
        "Newton curvature from second differences where positive definite; one free parameter: Newton "
        "steps on the profiled chi^2, each start kept between its grid neighbours), two-image start + grid "
        "multi-start refined from distinct basins (the 4 best local minima of chi^2 on the grid, the "
        "brackets of a coarse profile's minima along the weakest parameter). Baseline: "
        "`scipy.optimize.curve_fit` around `evaluate` (TRF, registry bounds) "
        "from the registry defaults, scale free; a failure is an exception or a slope off by more than "
        "50 %. Target: speed-up >= 3 at equal or better accuracy, judged on the objective both "
        "minimise: a seed counts as worse where our chi^2 exceeds curve_fit's by more than 1e-6 "
        "relative (none may). The slope errors against the truth are shown, not judged: where "
        "curve_fit stops in a local minimum its slope can lie nearer the truth than the global "
        "minimum's (corrected-bk, noise 0.1, seed 4: our chi^2 22.97 at n = 10, curve_fit's 23.47).",
        "",
        "| model | noise rel | seeds | median rel. slope error | 95 % CI coverage | ms / fit | "
        "baseline median error | baseline failures | baseline ms / fit | our chi^2 worse | "
        "speed-up (target 3) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    over = [
        "",
        "### Prepared model and `evaluate` against a bare numpy expression (18 co-located angles)",
        "",
        "Best of 7 repeats. Targets: `prepare(name, angles)(**params)` <= 2x, `evaluate` (validates its "
        "input) <= 10x the same closed form as a bare numpy expression (trigonometry included). The "
        "combined diffuse + lobe models are left out (no bare expression written for them). `evaluate` "
        "checks its parameters on every call and remembers the checked geometry and the model's prepared "
        "form for the last 64 (model, angles) pairs: \"evaluate\" is a repeated call at one geometry (as "
        "in a user's loop or curve_fit), \"new geometry\" a call whose geometry it has not seen (the "
        "memo cleared before each call: angle check, trigonometry and the form's geometry part).",
        "",
        "| model | bare numpy us | prepared us | prepared / bare | evaluate us | evaluate / bare | "
        "evaluate, new geometry us | new geometry / bare |",
        "|---|---|---|---|---|---|---|---|",
    ]
    import figures

    figs = [
        figures.figure(
            f"fit speed-up, {model}", (min(v), max(v)), "x",
            "median curve_fit + evaluate time / median fit_model time on the same 18 points, over "
            "the noise levels (multistart kept); met also needs our chi^2 no worse than "
            "curve_fit's on every seed", ">= 3x", min(v) >= 3.0 and worse_seeds[model] == 0)
        for model, v in speedups.items()
    ]
    figs += [
        figures.figure("prepared model / bare numpy", (min(prep_ratio), max(prep_ratio)), "x",
                       "time of prepare(name, 18 angles)(**params) / the same closed form as a bare "
                       "numpy expression, over every closed-form model", "<= 2x", max(prep_ratio) <= 2.0),
        figures.figure("evaluate / bare numpy", (min(eval_ratio), max(eval_ratio)), "x",
                       "time of evaluate(name, 18 angles, **params) (validates) / the bare numpy "
                       "expression, over every closed-form model", "<= 10x", max(eval_ratio) <= 10.0),
        figures.figure("evaluate at a new geometry / bare numpy", (min(cold_ratio), max(cold_ratio)), "x",
                       "time of evaluate(name, 18 angles, **params) at a geometry it has not seen "
                       "(memo cleared) / the bare numpy expression, over every closed-form model",
                       "<= 10x", max(cold_ratio) <= 10.0),
    ]
    return "\n".join(head + rows + over + overhead), figs


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import figures

    if "--overhead" in sys.argv[1:]:  # the prepare / evaluate table alone, printed, nothing saved
        overhead_rows = _overhead()[0]
        print("| model | bare numpy us | prepared us | prepared / bare | evaluate us | evaluate / bare | "
              "evaluate, new geometry us | new geometry / bare |\n|---|---|---|---|---|---|---|---|")
        print("\n".join(overhead_rows))
        sys.exit(0)
    result = main()
    figures.save("fit", result, Path(__file__).resolve().parent / "results")
    print(result[0])
