"""Fits: noise level -> error of the fitted slope against the truth -> time per fit, per model.

Data: the co-located curve of the model itself (0..85 deg in 5 deg steps), normalised, with
Gaussian noise sd = rel * (0.15 + f) (a floor plus a part proportional to the signal), divided by
the noisy 0 deg value, as `analysis.pipeline` hands it to the fits. For each model and noise level
over several seeds: median |slope - truth| / truth, 95 % interval coverage, median time per fit.
Baseline measured in the same run on the same data: `scipy.optimize.curve_fit` (TRF inside the
registry bounds, scale as a free parameter, the registry defaults as start, no profiling, no
multi-start, one model call per Jacobian column) — the usual first attempt.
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
) -> tuple[float | None, float]:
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

    t0 = time.perf_counter()
    try:
        popt, _ = curve_fit(
            f, ANGLES, y, p0=p0, sigma=se, absolute_sigma=True, bounds=(lb, ub), max_nfev=4000
        )
        vals = dict(zip(names, popt[1:], strict=True))
        slope = vals["slope"] if "slope" in vals else vals["sigma"] / vals["T"]
    except (RuntimeError, ValueError):
        slope = None
    return slope, time.perf_counter() - t0


def main() -> str:
    """The Markdown section."""
    import warnings

    from analysis.fitting import fit_model

    rows = []
    t_all = time.perf_counter()
    for model, truth, fixed, seeds in CASES:
        m_true = _true_slope(truth)
        for rel in NOISE:
            errs, hits, times, b_errs, b_times, b_fail = [], 0, [], [], [], 0
            for seed in range(seeds):
                y, se = _data(model, truth, rel, seed)
                t0 = time.perf_counter()
                fit = fit_model(model, y, se, ANGLES, fixed=fixed)
                times.append(time.perf_counter() - t0)
                p = fit.params.get("slope")
                if p is not None:
                    errs.append(abs(p.value - m_true) / m_true)
                    hits += p.ci95 is not None and p.ci95[0] <= m_true <= p.ci95[1]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    bs, bt = _baseline(model, truth, fixed, y, se)
                b_times.append(bt)
                if bs is None or not np.isfinite(bs) or abs(bs - m_true) > 0.5 * m_true:
                    b_fail += 1
                else:
                    b_errs.append(abs(bs - m_true) / m_true)
            rows.append(
                f"| {model} | {rel:g} | {seeds} | {np.median(errs):.2e} | {hits}/{seeds} | "
                f"{1e3 * np.median(times):.1f} | "
                f"{(f'{np.median(b_errs):.2e}' if b_errs else '–')} | {b_fail}/{seeds} | "
                f"{1e3 * np.median(b_times):.1f} |"
            )
    wall = time.perf_counter() - t_all
    cores = len(__import__("os").sched_getaffinity(0))
    head = [
        "## Fits: noise -> slope error -> time per fit",
        "",
        f"Machine: {platform.machine()}, {cores} cores, Python {platform.python_version()}; the whole "
        f"benchmark took {wall:.1f} s. Data: the model's own co-located curve at 0..85 deg (18 angles), "
        "noise sd = rel x (0.15 + f), normalised by the noisy 0 deg value. `analysis.fitting.fit_model`: "
        "registry bounds, log-space positive parameters, the scale profiled out, vectorised "
        "finite-difference Jacobians, two-image start + grid multi-start (4). Baseline: "
        "`scipy.optimize.curve_fit` (TRF, registry bounds) from the registry defaults, scale free; a "
        "failure is an exception or a slope off by more than 50 %.",
        "",
        "| model | noise rel | seeds | median rel. slope error | 95 % CI coverage | ms / fit | "
        "baseline median error | baseline failures | baseline ms / fit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    return "\n".join(head + rows)


if __name__ == "__main__":
    text = main()
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "fit.md").write_text(text + "\n")
    print(text)
