"""The 8-bit sRGB slope bias of sim-wallpaper (issue 13): the inverse of an assumed tone curve.

sim-wallpaper (png8, `[analysis] response = "srgb"`) captured and analysed (corrected-bk only) at
seeds 1-10, three ways on the same seed (same photons):
- png8 with the mean-preserving table on the frame's stated sensor DN lattice (eqs. A1-A2,
  analysis/radiometry/assumed.py), the production path;
- png8 with the plain centre inverse T^-1(z / 255) (the baseline before it: the lattice is hidden
  from `analysis.frames` for that run);
- png16 linear output (no tone curve, the high-precision reference of the same scene).
pull = (slope - 0.60) / stderr. With unbiased, calibrated errors the mean of n pulls has sd
1/sqrt(n): target |mean pull| <= 3 / sqrt(n) for the production path.

    python bench/bench_png8.py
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

SEEDS = list(range(1, 11))


def _truth() -> float:
    """The scene's true slope, from the config the bench captures (not typed here)."""
    from gonio.config import load_config

    return float(load_config(REPO / "configs" / "sim-wallpaper.toml", []).scene.material.params["slope"])


def _run(seed: int, overrides: list[str], plain: bool) -> tuple[float, float]:
    import analysis.frames as frames
    from gonio.backends import capture_config
    from gonio.commands.analyze import analyze_session
    from gonio.config import load_config

    lattice = frames.sensor_lattice
    with tempfile.TemporaryDirectory() as td:
        s = Path(td) / "s"
        cfg = load_config(REPO / "configs" / "sim-wallpaper.toml", [f"scene.seed={seed}", *overrides])
        capture_config(cfg, s)
        if plain:  # the baseline: the frame's sensor lattice hidden, the centre inverse
            frames.sensor_lattice = lambda meta: None
        try:
            rep = analyze_session(s, Path(td) / "a", models="corrected-bk", html=False)
        finally:
            frames.sensor_lattice = lattice
        p = rep.data["fits"]["corrected-bk"]["params"]["slope"]
        return p["value"], p["stderr"]


def main() -> tuple[str, list[dict]]:
    truth = _truth()
    t0 = time.perf_counter()
    rows = []
    for seed in SEEDS:
        a2 = _run(seed, [], plain=False)
        centre = _run(seed, [], plain=True)
        ref = _run(seed, ['scene.sensor.output="png16"', 'analysis.response="linear"'], plain=False)
        rows.append((seed, a2, centre, ref))
    pull = {k: np.array([(r[i][0] - truth) / r[i][1] for r in rows]) for i, k in ((1, "a2"), (2, "centre"),
                                                                                   (3, "png16"))}
    diff = np.array([(r[1][0] - r[3][0]) / r[3][1] for r in rows])
    n = len(rows)
    limit = 3.0 / np.sqrt(n)
    lines = [
        "## sim-wallpaper 8-bit sRGB slope bias (issue 13)",
        "",
        "| seed | slope png8 A1-A2 | pull | slope png8 centre inverse | pull | slope png16 | pull |",
        "|---|---|---|---|---|---|---|",
        *[f"| {s} | {a[0]:.6f} | {(a[0] - truth) / a[1]:+.2f} | {c[0]:.6f} | {(c[0] - truth) / c[1]:+.2f} | "
          f"{r[0]:.6f} | {(r[0] - truth) / r[1]:+.2f} |" for s, a, c, r in rows],
        "",
        f"Mean pull: png8 with eqs. A1-A2 {pull['a2'].mean():+.2f} (target |mean| <= 3/sqrt({n}) = "
        f"{limit:.2f}), png8 centre inverse {pull['centre'].mean():+.2f}, png16 linear "
        f"{pull['png16'].mean():+.2f}. Mean (png8 A1-A2 - png16) / png16 stderr on the same seed: "
        f"{diff.mean():+.2f}. Run took {time.perf_counter() - t0:.0f} s (2 shared cores: an upper bound).",
    ]
    figs = [
        figure("wallpaper png8 slope mean pull", float(pull["a2"].mean()), "",
               f"mean of (slope - {truth:g}) / stderr of corrected-bk, sim-wallpaper png8 seeds "
               f"{SEEDS[0]}-{SEEDS[-1]}, "
               "8-bit inverse on the sensor lattice (eqs. A1-A2)", f"|mean| <= {limit:.2f}",
               bool(abs(pull["a2"].mean()) <= limit)),
        figure("wallpaper png8 slope mean pull, centre inverse", float(pull["centre"].mean()), "",
               "the same with the plain sRGB inverse at the code centres (the baseline)"),
        figure("wallpaper png16 slope mean pull", float(pull["png16"].mean()), "",
               "the same seeds with 16-bit linear output (the reference)"),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("png8", result, HERE / "results")
    print(result[0])
