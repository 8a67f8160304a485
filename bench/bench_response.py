"""Error of the recovered camera response against the number of bracket exposures, and its cost.

Scene: configs/sim-webcam.toml (8-bit, logarithmic tone curve tabulated at 33 points, 20 %
vignetting), sample at 0 deg, seed 11 (not the seed that chose the uncertainty factor). The
bracket spans -10 .. +3 stops around camera.exposure_s with N evenly spaced exposures. For each
N: the capture time, the recovery time (OpenCV Robertson on all pixels plus 8 pixel subsets for
the uncertainty, each with the mean-preserving correction of eq. R3, analysis.radiometry.response),
and against the exact inverse of the simulated camera (sim.sensor.code_means, normalised at the
file's norm code like the recovered curve): the median and maximum relative error over codes
15..250, the median over the dark codes 4..14 (where the dark angles' windows sit and eq. R3
matters), the fraction of codes 15..250 whose error lies within 1.96 stated standard
uncertainties (0.95 expected), and the bracket's coverage. OpenCV's Robertson curve without eq.
R3 and Debevec (least squares with smoothing, OpenCV defaults) for comparison. Target
(Robertson + R3): median relative error <= 0.1 % over codes 15..250 (well below the 8-bit code
step, 0.4 % to 3 % of the signal there). Run as a script it writes bench/results/response.md and
response.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

RUNS = (  # method, exposures, eq. R3 applied
    ("robertson", 7, True),
    ("robertson", 14, True),
    ("robertson", 27, True),
    ("robertson", 53, True),
    ("robertson", 79, True),
    ("robertson", 53, False),
    ("debevec", 27, False),
    ("debevec", 53, False),
)

CODES = np.arange(15, 251)
DARK_CODES = np.arange(4, 15)
TARGET_MEDIAN = 1e-3


def _truth(cfg: object) -> np.ndarray:
    from sim.sensor import code_means

    s = cfg.scene.sensor
    return code_means(s.response, s.bit_depth, s.black_level)


def main() -> tuple[str, list[dict]]:
    """Run the benchmark; the Markdown section and its figures."""
    import figures

    from analysis.radiometry.response import recover_response
    from gonio import backends
    from gonio.commands.calibrate import capture_bracket
    from gonio.config import load_config

    cfg = load_config(ROOT / "configs" / "sim-webcam.toml", ["scene.seed=11"])
    truth = _truth(cfg)
    rows = []
    for method, n, correct in RUNS:
        exposures = [0.01 * 2.0**s for s in np.linspace(-10.0, 3.0, n)]
        t0 = time.perf_counter()
        rig = backends.build_rig(cfg)
        try:
            frames, _ = capture_bracket(rig, 0.0, exposures, 1.0)
        finally:
            rig.close()
        t1 = time.perf_counter()
        try:
            curve = recover_response([f.pixels for f in frames], exposures, method, 8, correct=correct)
        except ValueError as exc:
            rows.append(
                (
                    method,
                    correct,
                    n,
                    t1 - t0,
                    time.perf_counter() - t1,
                    None,
                    None,
                    None,
                    str(exc),
                    None,
                    None,
                )
            )
            continue
        t2 = time.perf_counter()
        g, u = curve.linear[:, 0], curve.uncertainty[:, 0]
        truth_n = truth / truth[curve.norm_code]
        rel = np.abs(g[CODES] - truth_n[CODES]) / truth_n[CODES]
        dark = np.abs(g[DARK_CODES] - truth_n[DARK_CODES]) / truth_n[DARK_CODES]
        keep = u[CODES] > 0
        inside = float(np.mean(np.abs(g[CODES] - truth_n[CODES])[keep] <= 1.96 * u[CODES][keep]))
        rows.append(
            (
                method,
                correct,
                n,
                t1 - t0,
                t2 - t1,
                float(np.median(rel)),
                float(np.max(rel)),
                inside,
                "",
                curve.coverage,
                float(np.median(dark)),
            )
        )
    ok = [r for r in rows if r[5] is not None]
    best = min(r[5] for r in ok if r[0] == "robertson" and r[1]) if ok else float("nan")
    met = [r[2] for r in ok if r[0] == "robertson" and r[1] and r[5] <= TARGET_MEDIAN]
    lines = [
        "## Camera response recovery (bench_response.py)",
        "",
        "configs/sim-webcam.toml (320 x 240, 8-bit, log tone curve, 20 % vignetting), seed 11, sample at",
        "0 deg; bracket -10..+3 stops, N exposures; OpenCV Robertson + 8 pixel subsets (uncertainty).",
        "Errors against the exact inverse of the simulated camera (sim.sensor.code_means: the mean",
        "linear signal of the 12-bit DNs behind each code), both normalised at the file's norm code.",
        "Times are wall-clock on a 2-core machine shared with other jobs: upper bounds.",
        "",
        "| method | eq. R3 | exposures N | stop spacing | capture (s) | recovery (s) | median rel. error "
        "15..250 | max rel. error | median rel. error 4..14 | codes within 1.96 u | coverage |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, correct, n, tc, tr, med, mx, inside, why, cov, dark in rows:
        r3 = "yes" if correct else "no"
        if med is None:
            lines.append(
                f"| {method} | {r3} | {n} | {13.0 / (n - 1):.2f} | {tc:.2f} | {tr:.2f} | failed: {why} "
                "| | | | |"
            )
            continue
        lines.append(
            f"| {method} | {r3} | {n} | {13.0 / (n - 1):.2f} | {tc:.2f} | {tr:.2f} | {100 * med:.3f} % "
            f"| {100 * mx:.2f} % | {100 * dark:.2f} % | {100 * inside:.1f} % | {cov:.2f} |"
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
        "Eq. R3 (the mean-preserving correction) matters at the dark codes: OpenCV's conditional mean",
        "E[x | z] leans low there where the noise spans a code; the windows of the steep lobe's grazing",
        "angles sit at those codes (sim-webcam: 70 deg at codes 6..12).",
    ]
    std = [r for r in ok if r[0] == "robertson" and r[1] and r[2] == 53]
    plain = [r for r in ok if r[0] == "robertson" and not r[1] and r[2] == 53]
    figs = []
    if std:
        r = std[0]
        figs.append(
            figures.figure(
                "response recovery median error (codes 15..250, N = 53)",
                100 * r[5],
                "%",
                "median |g - g_true| / g_true of the recovered 8-bit response (Robertson + eq. R3, 53 "
                "exposures, sim-webcam seed 11) against sim.sensor.code_means",
                f"<= {100 * TARGET_MEDIAN:.1f} %",
                r[5] <= TARGET_MEDIAN,
            )
        )
        figs.append(
            figures.figure(
                "response recovery time (N = 53)",
                r[4],
                "s",
                "wall time of recover_response: OpenCV Robertson on all pixels and 8 subsets, each with eq. "
                "R3 (upper bound: shared 2-core machine)",
            )
        )
        if plain:
            figs.append(
                figures.figure(
                    "response dark-code error with / without eq. R3 (codes 4..14, N = 53)",
                    (100 * r[10], 100 * plain[0][10]),
                    "%",
                    "median relative error of the recovered response over codes 4..14 with the mean-"
                    "preserving correction (low end) and OpenCV's Robertson curve alone (high end)",
                )
            )
    return "\n".join(lines), figs


if __name__ == "__main__":
    import figures

    result = main()
    figures.save("response", result, HERE / "results")
    print(result[0])
