"""Does the propagated response error (analysis.radiometry.propagate, eq. P3) match the error the
recovered response really puts into the slope?

Per seed (configs/sim-webcam.toml without vignetting, so that no flat field is needed; seeds 21..26,
none of which chose a knob): `gonio calibrate response`, one session, analysed twice: with the
recovered response file and with the exact inverse of the simulated camera (sim.sensor.code_means,
same norm code). The difference of the two fitted slopes is the error the recovered curve causes;
z = difference / u_resp(slope). Honest propagation gives z of unit spread: the rms of z is judged
against the two-sided 95 % band of a chi distribution with n degrees of freedom (z's mean is not
estimated). Run as a script it writes bench/results/response_error.md and response_error.json.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

SEEDS = (21, 22, 23, 24, 25, 26)


def main() -> tuple[str, list[dict]]:
    """Run the benchmark; the Markdown section and its figures."""
    import figures
    from scipy.stats import chi2

    from gonio import backends
    from gonio.commands.analyze import analyze_session
    from gonio.commands.calibrate import calibrate_response
    from gonio.config import load_config
    from sim.sensor import code_means

    config = ROOT / "configs" / "sim-webcam.toml"
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for seed in SEEDS:
            over = [f"scene.seed={seed}", "scene.sensor.vignetting=0.0"]
            d = Path(tmp) / str(seed)
            cfg = load_config(config, over)
            calibrate_response(cfg, d / "r.json")
            doc = json.loads((d / "r.json").read_text())
            s = cfg.scene.sensor
            truth = code_means(s.response, s.bit_depth, s.black_level)
            truth = truth / truth[doc["norm_code"]]
            doc["channels"] = [{**doc["channels"][0], "linear": [float(v) for v in truth]}]
            doc["channels"][0].pop("members")
            (d / "t.json").write_text(json.dumps(doc))
            backends.capture_config(cfg, d / "session")
            fit = {}
            for name in ("r", "t"):
                rep = analyze_session(
                    d / "session",
                    d / f"a-{name}",
                    overrides=[f'analysis.response="file:{d / name}.json"'],
                    html=False,
                )
                fit[name] = rep
            p = fit["r"].fits["fresnel-rough"].params["slope"]
            q = fit["t"].fits["fresnel-rough"].params["slope"]
            u = fit["r"].data["radiometry"]["response"]["propagation"]["fits"]["fresnel-rough"]["slope"]
            rows.append((seed, p.value, q.value, u, q.stderr))
    seconds = time.perf_counter() - t0
    z = [(r[1] - r[2]) / r[3] for r in rows]
    n = len(z)
    rms = math.sqrt(sum(v * v for v in z) / n)
    lo, hi = math.sqrt(chi2.ppf(0.025, n) / n), math.sqrt(chi2.ppf(0.975, n) / n)
    met = lo <= rms <= hi
    lines = [
        "## Propagated response error against the real one (bench_response_error.py)",
        "",
        "configs/sim-webcam.toml without vignetting (no flat field), one response calibration and one",
        "session per seed; the slope fitted with the recovered response file and with the exact inverse",
        "response (sim.sensor.code_means). u_resp: the response's standard error of the slope (eq. P3 of",
        f"analysis.radiometry.propagate). {seconds:.0f} s wall on a shared 2-core machine.",
        "",
        "| seed | slope (recovered response) | slope (exact response) | difference | u_resp | z "
        "| fit se (exact) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (seed, a, b, u, se), zi in zip(rows, z, strict=True):
        lines.append(f"| {seed} | {a:.5f} | {b:.5f} | {a - b:+.6f} | {u:.6f} | {zi:+.2f} | {se:.6f} |")
    lines += [
        "",
        f"rms z = {rms:.2f} over {n} seeds; the 95 % band of an honest rms is {lo:.2f} .. {hi:.2f}: "
        f"{'met' if met else 'not met'}. Compare u_resp with the fit's own standard error (last column):",
        "at one exposure per angle the response term is of the same order.",
    ]
    figs = [
        figures.figure(
            "propagated response error: rms z of the slope",
            rms,
            "",
            f"rms over {n} seeds of (slope with the recovered response - slope with the exact one) / "
            "u_resp(slope) of eq. P3 (sim-webcam without vignetting)",
            f"in the chi 95 % band {lo:.2f} .. {hi:.2f}",
            met,
        )
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    import figures

    result = main()
    figures.save("response_error", result, HERE / "results")
    print(result[0])
