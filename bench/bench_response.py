"""Error of the recovered camera response against the number of bracket exposures, and its cost.

Scene: configs/sim-webcam.toml (8-bit, logarithmic tone curve tabulated at 33 points, 20 %
vignetting), sample at 0 deg, seed 11 (not the seed that chose the uncertainty factor). The
bracket spans -10 .. +3 stops around camera.exposure_s with N evenly spaced exposures. For each
N: the capture time, the recovery time (OpenCV Robertson on all pixels plus 8 pixel subsets for
the uncertainty, analysis.radiometry.response), and against the exact inverse of the simulated
tone curve (normalised at code 128 like the recovered one) over codes 15..250: the median and
maximum relative error, and the fraction of codes whose error lies within 1.96 stated standard
uncertainties (0.95 expected), and the bracket's coverage. Debevec (least squares with smoothing,
OpenCV defaults) for comparison at two N. Target (Robertson): median relative error <= 0.1 % (well
below the 8-bit code step, 0.4 % to 3 % of the signal at codes 15..250). Run as a script it writes
bench/results/response.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

RUNS = (
    ("robertson", 7),
    ("robertson", 14),
    ("robertson", 27),
    ("robertson", 53),
    ("robertson", 79),
    ("debevec", 27),
    ("debevec", 53),
)

CODES = np.arange(15, 251)
TARGET_MEDIAN = 1e-3


def _truth(cfg: object) -> np.ndarray:
    curve = np.asarray(cfg.scene.sensor.response.curve, dtype=float)
    s = np.interp(np.arange(256) / 255.0, curve, np.linspace(0.0, 1.0, curve.size))
    return s


def main() -> tuple[str, list[dict]]:
    """Run the benchmark; the Markdown section and its figures."""
    from analysis.radiometry.response import recover_response
    from gonio import backends
    from gonio.commands.calibrate import capture_bracket
    from gonio.config import load_config

    cfg = load_config(ROOT / "configs" / "sim-webcam.toml", ["scene.seed=11"])
    truth = _truth(cfg)
    rows = []
    for method, n in RUNS:
        exposures = [0.01 * 2.0**s for s in np.linspace(-10.0, 3.0, n)]
        t0 = time.perf_counter()
        rig = backends.build_rig(cfg)
        try:
            frames, _ = capture_bracket(rig, 0.0, exposures, 1.0)
        finally:
            rig.close()
        t1 = time.perf_counter()
        try:
            curve = recover_response([f.pixels for f in frames], exposures, method, 8)
        except ValueError as exc:
            rows.append((method, n, t1 - t0, time.perf_counter() - t1, None, None, None, str(exc), None))
            continue
        t2 = time.perf_counter()
        g, u = curve.linear[:, 0], curve.uncertainty[:, 0]
        truth_n = truth / truth[curve.norm_code]
        rel = np.abs(g[CODES] - truth_n[CODES]) / truth_n[CODES]
        keep = u[CODES] > 0
        inside = float(np.mean(np.abs(g[CODES] - truth_n[CODES])[keep] <= 1.96 * u[CODES][keep]))
        rows.append(
            (
                method,
                n,
                t1 - t0,
                t2 - t1,
                float(np.median(rel)),
                float(np.max(rel)),
                inside,
                "",
                curve.coverage,
            )
        )
    ok = [r for r in rows if r[4] is not None]
    best = min(r[4] for r in ok) if ok else float("nan")
    met = [r[1] for r in ok if r[0] == "robertson" and r[4] <= TARGET_MEDIAN]
    lines = [
        "## Camera response recovery (bench_response.py)",
        "",
        "configs/sim-webcam.toml (320 x 240, 8-bit, log tone curve, 20 % vignetting), seed 11, sample at",
        "0 deg; bracket -10..+3 stops, N exposures; OpenCV Robertson + 8 pixel subsets (uncertainty).",
        "Errors against the exact inverse tone curve over codes 15..250, both normalised at code 128.",
        "Times are wall-clock on a 2-core machine shared with other jobs: upper bounds.",
        "",
        "| method | exposures N | stop spacing | capture (s) | recovery (s) | median rel. error "
        "| max rel. error | codes within 1.96 u | coverage |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for method, n, tc, tr, med, mx, inside, why, cov in rows:
        if med is None:
            lines.append(
                f"| {method} | {n} | {13.0 / (n - 1):.2f} | {tc:.2f} | {tr:.2f} | failed: {why} | | | |"
            )
            continue
        lines.append(
            f"| {method} | {n} | {13.0 / (n - 1):.2f} | {tc:.2f} | {tr:.2f} | {100 * med:.3f} % "
            f"| {100 * mx:.2f} % | {100 * inside:.1f} % | {cov:.2f} |"
        )
    verdict = f"met from N = {min(met)} on" if met else f"not met (best median {100 * best:.3f} %)"
    lines += [
        "",
        f"Target median relative error <= {100 * TARGET_MEDIAN:.1f} %: {verdict}. A stop spacing wider than",
        "the scene's own spread of radiance (vignetting and texture: about 0.3 stop here) leaves a ripple",
        "with the period of the exposure ladder that no pixel constrains; the default of",
        "`gonio calibrate response` is N = 53 (0.25 stop). `coverage` (analysis.radiometry.response) is",
        "the evenness of the sampled exposure levels (5th / 95th percentile of their histogram); below",
        "0.5 the stated uncertainty does not cover that ripple and `gonio calibrate response` warns.",
    ]
    return "\n".join(lines), _figures(ok, met)


def _figures(ok: list[tuple], met: list[int]) -> list[dict]:
    """Machine-readable figures (bench/figures.py) of the rows that recovered a curve."""
    sys.path.insert(0, str(HERE))
    from figures import figure

    default = [r for r in ok if r[0] == "robertson" and r[1] == 53]
    figs = [
        figure("response recovery error, Robertson at 0.25 stop (N = 53)", 100 * default[0][4], "%",
               "median |g - g_true| / g_true over codes 15..250 of the recovered inverse tone curve against "
               "the exact one (configs/sim-webcam.toml, both normalised at code 128)",
               f"<= {100 * TARGET_MEDIAN:g} %", default[0][4] <= TARGET_MEDIAN)
    ] if default else []
    figs.append(figure("response recovery time", (min(r[3] for r in ok), max(r[3] for r in ok)), "s",
                       "wall time of recover_response (OpenCV + 8 pixel subsets) over the methods and "
                       "bracket sizes that recovered a curve"))
    figs.append(figure("smallest Robertson bracket meeting the error target", min(met) if met else 0,
                       "exposures",
                       f"fewest exposures over -10..+3 stops whose median relative error is <= "
                       f"{100 * TARGET_MEDIAN:g} % (0: none met)", "<= 53 (the default)",
                       bool(met) and min(met) <= 53))
    return figs


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    from figures import save

    result = main()
    save("response", result, HERE / "results")
    print(result[0])
