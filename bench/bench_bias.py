"""The demo's slope bias (issue 13): noiseless renders against the model, and the slope's pull over
seeds of the simulated sandpaper.

1. Noiseless: the demo scene (sim-sandpaper) rendered without noise (sim.render, analytic
   coverage), windowed and texture-corrected as the analysis does (`analysis.window`, eqs. W4-W5);
   the largest |window mean / reference - f(theta) / f(0)| relative over the angles with
   f > 1e-3, against the high-precision reference: the model itself (analysis.models).
2. Seeds: `gonio` capture + analysis (corrected-bk only) of sim-sandpaper at seeds 30-41; pull =
   (slope - 0.63) / stderr. With calibrated, unbiased errors the mean of n pulls has sd 1/sqrt(n):
   target |mean pull| <= 3 / sqrt(n).
3. Cost: `sample_edges` on the demo's 0 deg frame (640 x 480), the knob's price.

    python bench/bench_bias.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402

SEEDS = list(range(30, 42))


def _noiseless() -> tuple[float, float]:
    """(max relative residual of the window means, seconds of sample_edges on the 0 deg frame)."""
    from dataclasses import replace

    from analysis import window as W
    from analysis.models.geometry import RigGeometry
    from gonio.config import load_config
    from sim.render import Renderer
    from sim.scene import model_factor

    cfg = load_config(REPO / "configs" / "sim-sandpaper.toml", [])
    rig = RigGeometry(cfg.geometry.rig, cfg.geometry.camera_angle_deg)
    r = Renderer(cfg.scene, rig)
    angles = np.arange(0.0, 86.0, 5.0)
    images = [r.radiance(a).to_array().astype(np.float64) for a in angles]
    windows, _ = W.locate_windows(images, list(angles), margin_px=8)
    z = np.zeros(images[0].shape, dtype=bool)
    stats = [
        replace(W.window_stats(i, [i], z, z, w), valid=True) for i, w in zip(images, windows, strict=True)
    ]
    out = W.add_texture_sampling(stats, list(angles), 0.0)
    f = np.array([float(model_factor(cfg.scene.material, a)) for a in angles])
    res = [abs(s.mean / out[0].mean / (fi / f[0]) - 1.0) for s, fi in zip(out, f, strict=True) if fi > 1e-3]
    region, _ = W.detect_sample(images[0].astype(np.float32))
    t0 = time.perf_counter()
    for _ in range(20):
        W.sample_edges(images[0], region)
    return float(max(res)), (time.perf_counter() - t0) / 20


def _seeds() -> list[tuple[int, float, float, float]]:
    from gonio.backends import capture_config
    from gonio.commands.analyze import analyze_session
    from gonio.config import load_config

    rows = []
    for seed in SEEDS:
        with tempfile.TemporaryDirectory() as td:
            s = Path(td) / "s"
            capture_config(load_config(REPO / "configs" / "sim-sandpaper.toml", [f"scene.seed={seed}"]), s)
            rep = analyze_session(s, Path(td) / "a", models="corrected-bk", html=False)
            fit = rep.data["fits"]["corrected-bk"]
            p = fit["params"]["slope"]
            rows.append((seed, p["value"], p["stderr"], fit["chi2_reduced"]))
    return rows


def main() -> tuple[str, list[dict]]:
    t0 = time.perf_counter()
    resid, t_edges = _noiseless()
    rows = _seeds()
    from gonio.config import load_config

    truth = float(load_config(REPO / "configs" / "sim-sandpaper.toml", []).scene.material.params["slope"])
    pulls = np.array([(v - truth) / se for _, v, se, _ in rows])
    rel = np.array([v / truth - 1.0 for _, v, _, _ in rows])
    chi2 = np.array([c for *_, c in rows])
    n = len(rows)
    limit = 3.0 / np.sqrt(n)
    lines = [
        "## Demo slope bias (issue 13)",
        "",
        f"Noiseless demo scene: largest relative residual of the window means against the model "
        f"{resid:.1e} (before the fix 1.5e-4). `sample_edges` on the 640 x 480 frame: "
        f"{1e3 * t_edges:.2f} ms.",
        "",
        "| seed | slope | stderr | pull | reduced chi2 |",
        "|---|---|---|---|---|",
        *[f"| {s} | {v:.6f} | {se:.2e} | {(v - truth) / se:+.2f} | {c:.3f} |" for s, v, se, c in rows],
        "",
        f"Mean pull {pulls.mean():+.2f} (target |mean| <= 3/sqrt({n}) = {limit:.2f}), rms pull "
        f"{np.sqrt(np.mean(pulls**2)):.2f}, mean relative bias {rel.mean():+.1e}, median reduced chi2 "
        f"{np.median(chi2):.2f}. Before the fix, over seeds 1, 30-38, 40-49: mean pull +1.76, "
        f"mean relative bias +1.9e-4. Run took {time.perf_counter() - t0:.0f} s (2 shared cores: "
        "an upper bound).",
    ]
    figs = [
        figure("noiseless window-mean residual", resid, "", "largest |window mean / reference / "
               "(f(theta)/f(0)) - 1| on the noiseless demo render, angles with f > 1e-3", "< 1e-5",
               resid < 1e-5),
        figure("slope mean pull over seeds", float(pulls.mean()), "", f"mean of (slope - {truth:g}) / stderr "
               f"of corrected-bk over sim-sandpaper seeds {SEEDS[0]}-{SEEDS[-1]}",
               f"|mean| <= {limit:.2f}", bool(abs(pulls.mean()) <= limit)),
        figure("sample_edges time", 1e3 * t_edges, "ms", "sub-pixel edges of the 640 x 480 demo frame"),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("bias", result, HERE / "results")
    print(result[0])
