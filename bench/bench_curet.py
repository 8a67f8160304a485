"""CUReT: every model fitted to all 61 samples of the CUReT BRDF database (205 geometries each).

Data: ../shared/data/curet/abrdf.dat with table.txt (read by analysis.tables.read_curet; BRDF x
cos theta_i, non-positive entries excluded; CUReT's overflow files are not in the shared copy, so
saturation is not checked: the path is tested with synthetic files, tests/tables/test_fit_cli.py).
No stderr: each fit estimates its error model by maximum likelihood (analysis.fitting.misfit:
sd^2 = (rel yhat)^2 + abs^2; reweighted refits warm-started, the variance function damped), its
intervals include that misfit, and the models are ranked by AIC and BIC of the full Gaussian
likelihood. Relative RMS misfit = sqrt(mean(((y - yhat) / y)^2)). Fit time: one model on one
sample, all reweighted refits included, wall time in a worker process (2 processes through dask's
local process scheduler, on a machine shared with other jobs: upper bounds). Skipped, with a
message, where the data are absent.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from figures import figure, save  # noqa: E402  (bench/figures.py)

DATA = ROOT / ".." / "shared" / "data" / "curet"
MODELS = ["lambert", "oren-nayar", "vh-rough", "corrected-bk", "lambert+vh-rough", "oren-nayar+vh-rough"]
SHORT = {"lambert": "L", "oren-nayar": "ON", "vh-rough": "VH", "corrected-bk": "FBK",
         "lambert+vh-rough": "L+VH", "oren-nayar+vh-rough": "ON+VH"}
WORKERS = 2


def _v(p: dict | None, digits: int = 3) -> str:
    if not p or p.get("value") is None:
        return "–"
    v = p["value"]
    ci = p.get("ci95")
    at = "\\*" if p.get("at_bound") else ""
    if not ci:
        return f"{v:.{digits}g}{at} (no CI)"
    return f"{v:.{digits}g}{at} [{ci[0]:.{digits}g}, {ci[1]:.{digits}g}]"


def run() -> tuple[list[dict], float]:
    """Fit every model to every sample (2 worker processes); the report documents and wall time."""
    import dask

    from analysis.tables import read_curet
    from gonio.batch import compute, fit_table_task

    tables = read_curet(DATA / "abrdf.dat", "all")
    t0 = time.perf_counter()
    task = dask.delayed(fit_table_task, pure=True)
    res = compute([task(t, MODELS, "misfit", False) for t in tables], None, WORKERS)
    return [r["data"] for r in res], time.perf_counter() - t0


WALL_TARGET_S = 120.0  # the bench budget of a `make bench` part (about 2 minutes)


def main() -> str | tuple[str, list[dict]]:
    """The Markdown section (bench/results/curet.md) and its figures (bench/figures.py)."""
    from analysis.fitting.misfit import MAX_ITER

    if not (DATA / "abrdf.dat").exists() or not (DATA / "table.txt").exists():
        return f"## CUReT: all 61 samples\n\nSkipped: CUReT data not found: {DATA.resolve()}\n"
    load0 = os.getloadavg()[0]
    docs, wall = run()
    cores = len(os.sched_getaffinity(0))
    load = f"load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after the run"
    lines = [
        "## CUReT: every model on all 61 samples",
        "",
        __doc__.strip().split("\n\n", 1)[1].replace("\n", " "),
        "",
        f"Machine: {platform.machine()}, {cores} cores, Python {platform.python_version()}; "
        f"{WORKERS} worker processes; {len(docs)} samples x {len(MODELS)} models in {wall:.1f} s wall "
        f"({load}); "
        f"generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "Models: " + ", ".join(f"{SHORT[m]} = {m}" for m in MODELS) + " (the last two: diffuse term plus a "
        "very-rough V-H lobe, analysis/models/combined.py).",
        "",
    ]
    best_aic = {m: 0 for m in MODELS}
    best_bic = {m: 0 for m in MODELS}
    rr = {m: [] for m in MODELS}
    secs = {m: [] for m in MODELS}
    for d in docs:
        best_aic[d["best_model"]] += 1
        best_bic[d["best_model_bic"]] += 1
        for m in MODELS:
            f = d["fits"][m]
            if f.get("relative_rms") is not None:
                rr[m].append(f["relative_rms"])
            secs[m].append(f["seconds"])
    lines += [
        "### Summary",
        "",
        "| model | best by AIC | best by BIC | median relative RMS misfit | samples with misfit < 10 % | "
        "median fit time (s) | max fit time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in MODELS:
        r = np.array(rr[m])
        lines.append(
            f"| {m} | {best_aic[m]} | {best_bic[m]} | {100 * np.median(r):.1f} % | {int(np.sum(r < 0.10))} | "
            f"{np.median(secs[m]):.3f} | {np.max(secs[m]):.2f} |"
        )
    lines += [
        "",
        "### Best model and relative RMS misfit per sample",
        "",
        "| # | sample | fitted / excluded | best (AIC) | best (BIC) | "
        + " | ".join(SHORT[m] for m in MODELS) + " |",
        "|---|---|---|---|---|" + "---|" * len(MODELS),
    ]
    for d in docs:
        s = d["source"]
        cells = []
        for m in MODELS:
            v = d["fits"][m].get("relative_rms")
            cells.append("–" if v is None else f"{100 * v:.1f} %")
        lines.append(
            f"| {s['sample']} | {s['name']} | {s['fitted']} / {s['excluded']} | {SHORT[d['best_model']]} | "
            f"{SHORT[d['best_model_bic']]} | " + " | ".join(cells) + " |"
        )
    lines += [
        "",
        "### Fitted parameters with 95 % intervals",
        "",
        "Slope = RMS slope m of vh-rough and corrected-bk (and of the combined models' lobe), sigma_alpha in "
        "degrees, n the refractive index of corrected-bk; d = diffuse_fraction. \\* = at a bound of the "
        "parameter (its interval is not meaningful).",
        "",
        "| # | sample | ON sigma_alpha | VH slope | FBK slope | FBK n | L+VH d | L+VH slope | "
        "ON+VH sigma_alpha | ON+VH d | ON+VH slope |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in docs:
        s = d["source"]
        f = d["fits"]
        p = {m: f[m]["params"] for m in MODELS}
        lines.append(
            f"| {s['sample']} | {s['name']} | {_v(p['oren-nayar'].get('sigma_alpha'))} | "
            f"{_v(p['vh-rough'].get('slope'))} | {_v(p['corrected-bk'].get('slope'))} | "
            f"{_v(p['corrected-bk'].get('n'))} | {_v(p['lambert+vh-rough'].get('diffuse_fraction'))} | "
            f"{_v(p['lambert+vh-rough'].get('slope'))} | {_v(p['oren-nayar+vh-rough'].get('sigma_alpha'))} | "
            f"{_v(p['oren-nayar+vh-rough'].get('diffuse_fraction'))} | "
            f"{_v(p['oren-nayar+vh-rough'].get('slope'))} |"
        )
    not_conv = [
        f"{d['source']['sample']} {SHORT[m]}" for d in docs for m in MODELS
        if not (d["fits"][m].get("error_model") or {}).get("converged", True)
    ]
    lines += [
        "",
        f"Error model not converged within {MAX_ITER} reweighted fits (the highest-likelihood fit visited is "
        f"reported): {len(not_conv)} of {len(docs) * len(MODELS)} fits"
        + (f" ({', '.join(not_conv)})" if not_conv else "") + ".",
    ]
    n_fits = len(docs) * len(MODELS)
    combined = best_aic["lambert+vh-rough"] + best_aic["oren-nayar+vh-rough"]
    paper = [m for m in MODELS if "+" not in m]
    best_single = min(paper, key=lambda m: np.median(rr[m]))
    figs = [
        figure("CUReT error models converged", n_fits - len(not_conv), f"of {n_fits}",
               f"fits (61 samples x {len(MODELS)} models) whose misfit error model converged: -2 log L "
               f"changing by < 0.1 between two reweighted fits within {MAX_ITER}", "all",
               not not_conv),
        figure("CUReT batch wall time", wall, "s",
               f"wall time of all {n_fits} fits through dask, {WORKERS} local worker processes, shared "
               "2-core machine (an upper bound)", f"<= {WALL_TARGET_S:g} s", wall <= WALL_TARGET_S),
        figure("CUReT samples best described by a diffuse term plus a V-H lobe", combined, "of 61",
               "samples whose best model by the likelihood AIC is lambert+vh-rough or oren-nayar+vh-rough"),
        figure(f"CUReT median relative RMS misfit, best single paper model ({best_single})",
               100 * float(np.median(rr[best_single])), "%",
               "median over the 61 samples of sqrt(mean(((y - yhat) / y)^2)) of the paper model "
               "(lambert, oren-nayar, vh-rough, corrected-bk) with the lowest median"),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("curet", result, ROOT / "bench" / "results")
    print(result if isinstance(result, str) else result[0])
