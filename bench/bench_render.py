"""Benchmark of the simulated camera: frame time at 1920 x 1080, edge error against supersampling,
and the error/time of the noise generators.

Run as `python bench/bench_render.py` (writes bench/results/render.md) or through bench/run_all.py.
All timings are CPU time of this single process (time.process_time), best of several repeats:
numpy's element-wise code is single-threaded, and CPU time is robust to other load on the machine.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402

from sim.config import SceneConfig  # noqa: E402
from sim.encode import encode_frame  # noqa: E402
from sim.render import Renderer  # noqa: E402
from sim.sensor import LAMBDA_EXACT, Sensor, gaussian_table, normal_draws  # noqa: E402


def _best(fn, repeats: int = 7) -> tuple[float, object]:
    """Best CPU time of this process over `repeats` calls (robust to other load on the machine)."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn()
        times.append(time.process_time() - t0)
    return min(times), out


def _scene(width_mm: float, height_mm: float, texture: str, **sensor: object) -> SceneConfig:
    s = {"width": 1920, "height": 1080, "bit_depth": 12}
    s.update(sensor)
    return SceneConfig.model_validate({
        "sample": {"width_mm": width_mm, "height_mm": height_mm, "albedo": 0.5},
        "material": {"model": "fresnel-rough", "params": {"slope": 0.63, "n": 1.5}},
        "texture": {"kind": texture, "contrast": 0.15, "scale_mm": 0.3},
        "geometry": {"mm_per_px": 0.1},
        "sensor": s,
        "light": {"electrons_per_s": 2.4e6, "background_e_per_s": 50.0},
    })


def _naive_frame(scene: SceneConfig, angle: float, rng: np.random.Generator) -> np.ndarray:
    """Baseline: every pixel point-sampled, the model evaluated per pixel, exact numpy draws."""
    from analysis.models import evaluate

    h, w = scene.sensor.height, scene.sensor.width
    p = scene.geometry.mm_per_px
    c = math.cos(math.radians(angle))
    x = (np.arange(w) + 0.5 - w / 2) * p / c
    y = (np.arange(h) + 0.5 - h / 2) * p
    half_w, half_h = scene.sample.width_mm / 2, scene.sample.height_mm / 2
    inside = (np.abs(x)[None, :] < half_w) & (np.abs(y)[:, None] < half_h)
    theta = np.full((h, w), float(angle))
    f = evaluate("fresnel-rough", theta, slope=0.63, n=1.5)
    f /= evaluate("fresnel-rough", 0.0, slope=0.63, n=1.5)
    rate = np.where(inside, 2.4e6 * 0.5 * f, 50.0)
    lam = rate * 0.01 + 0.01
    e = rng.poisson(lam) + 3.0 * rng.standard_normal((h, w))
    return np.clip(np.rint(np.minimum(e, 20000.0) / 5.0 + 64), 0, 4095).astype(np.uint16)


def frame_time_section() -> list[str]:
    lines = [
        "### Frame time, 1920 x 1080, 12-bit, exposure 10 ms",
        "",
        "render = `Renderer.radiance` (sample bounding box only, analytic edges, model once per frame);",
        "sensor = `Sensor.expose` (PRNU/DSNU, dark, shot + read noise, full well, ADC). Target < 30 ms.",
        "",
        "| sample (mm) | bbox at 0 deg (px) | texture | angle | render (ms) | sensor (ms) | total (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for size in ((60.0, 60.0), (150.0, 100.0)):
        for texture in ("none", "sandpaper"):
            scene = _scene(*size, texture)
            renderer, sensor = Renderer(scene), Sensor(scene.sensor, 0)
            sensor.fixed_pattern()
            for angle in (0.0, 30.0, 60.0):
                t_r, rad = _best(lambda a=angle, rr=renderer: rr.radiance(a))
                t_s, _ = _best(lambda r=rad, ss=sensor: ss.expose(r, 0.01, 1.0, 1))
                bbox = f"{int(size[0] * 10)} x {int(size[1] * 10)}"
                FRAME_MS.append((t_r + t_s) * 1e3)
                lines.append(
                    f"| {size[0]:.0f} x {size[1]:.0f} | {bbox} | {texture} | {angle:.0f} | {t_r * 1e3:.1f} | "
                    f"{t_s * 1e3:.1f} | {(t_r + t_s) * 1e3:.1f} |"
                )
    scene = _scene(150.0, 100.0, "none")
    rng = np.random.default_rng(0)
    t_naive, _ = _best(lambda: _naive_frame(scene, 30.0, rng), repeats=3)
    lines += [
        "",
        f"Baseline in the same run (150 x 100 mm, 30 deg): point-sampled full frame, model per pixel, "
        f"numpy Poisson + Ziggurat normal draws: **{t_naive * 1e3:.0f} ms** per frame (no anti-aliasing).",
        "",
        "Encoding the 150 x 100 mm sandpaper frame at 30 deg (zlib level 1 for PNG):",
        "",
        "| output | ms | bytes |",
        "|---|---|---|",
    ]
    scene = _scene(150.0, 100.0, "sandpaper")
    dn = Sensor(scene.sensor, 0).expose(Renderer(scene).radiance(30.0), 0.01, 1.0, 1)
    for output in ("png8", "png16", "tiff16", "dng"):
        t_e, enc = _best(lambda o=output: encode_frame(dn, o, 12, 64), repeats=3)
        lines.append(f"| {output} | {t_e * 1e3:.1f} | {len(enc[0])} |")
    return lines


def _reference_columns(w: int, width_px: float, level: float, bg: float, cols: np.ndarray) -> np.ndarray:
    """Edge-column values from exact coverage computed with mpmath at 50 digits."""
    import mpmath

    mpmath.mp.dps = 50
    half = mpmath.mpf(width_px) / 2
    xl, xr = mpmath.mpf(w) / 2 - half, mpmath.mpf(w) / 2 + half
    out = []
    for j in cols:
        cov = min(mpmath.mpf(int(j) + 1), xr) - max(mpmath.mpf(int(j)), xl)
        cov = max(mpmath.mpf(0), min(mpmath.mpf(1), cov))
        out.append(float(bg + (mpmath.mpf(level) - bg) * cov))
    return np.array(out)


def edge_section() -> list[str]:
    lines = [
        "### Anti-aliased edges: error against supersampling and time",
        "",
        "Untextured 60.03 x 40 mm sample, 640 x 480, 0.1 mm/px, fresnel-rough m = 0.63, at 37 deg. Error =",
        "max |value - reference| over the two edge columns relative to the sample level; the reference is",
        "the exact coverage of the edge columns computed with mpmath (50 digits). The texture column",
        "uses a Lambertian sandpaper sample at 80 deg (12 texels per pixel): RMS error over the sample",
        "against the analytic box filter, i.e. the aliasing that point sampling adds.",
        "",
        "| method | edge error | sandpaper 80 deg RMS error | time per frame (ms) |",
        "|---|---|---|---|",
    ]
    base = {"sample": {"width_mm": 60.03, "height_mm": 40.0, "albedo": 0.5},
            "material": {"model": "fresnel-rough", "params": {"slope": 0.63, "n": 1.5}},
            "geometry": {"mm_per_px": 0.1}, "sensor": {"width": 640, "height": 480},
            "light": {"electrons_per_s": 1e5, "background_e_per_s": 50.0}}
    plain = Renderer(SceneConfig.model_validate({**base, "texture": {"kind": "none"}}))
    lam = {"model": "lambert", "params": {}}
    sand = Renderer(SceneConfig.model_validate({**base, "material": lam, "texture": {
        "kind": "sandpaper", "contrast": 0.3, "scale_mm": 0.3}}))
    theta = 37.0
    exact = plain.radiance(theta, "analytic")
    x0, x1, _, _ = plain.bbox_px(theta)
    cols = np.array([int(math.floor(x0)), int(math.floor(x1))])
    level = float(exact.patch[exact.patch.shape[0] // 2, exact.patch.shape[1] // 2])
    ref = _reference_columns(640, x1 - x0, level, 50.0, cols)
    row = 240
    sand_exact = sand.radiance(80.0, "analytic").to_array().astype(float)
    mask = sand_exact > 1.01 * 50.0

    def measure(mode: str, n: int) -> tuple[float, float, float]:
        t, rad = _best(lambda: plain.radiance(theta, mode, n), repeats=5)
        frame = rad.to_array().astype(float)
        err = float(np.max(np.abs(frame[row, cols] - ref)) / level)
        s = sand.radiance(80.0, mode, n).to_array().astype(float)
        rms = float(np.sqrt(np.mean((s[mask] - sand_exact[mask]) ** 2)) / np.mean(sand_exact[mask]))
        return err, rms, t

    err, _, t = measure("analytic", 1)
    EDGE["analytic"] = err
    lines.append(f"| analytic coverage (default) | {err:.1e} | 0 (reference) | {t * 1e3:.2f} |")
    for n in (1, 2, 4, 8, 16, 32, 64):
        err, rms, t = measure("supersample", n)
        EDGE[f"supersample {n}"] = err
        lines.append(f"| supersample {n} x {n} | {err:.1e} | {rms:.1e} | {t * 1e3:.2f} |")
    return lines


def _ks_poisson(samples: np.ndarray, lam: float) -> float:
    """Kolmogorov distance between the empirical distribution of rounded samples and Poisson(lam)."""
    from scipy.special import pdtr

    k = np.arange(int(lam - 10 * math.sqrt(lam) - 5), int(lam + 10 * math.sqrt(lam) + 5))
    k = k[k >= 0]
    emp = np.searchsorted(np.sort(np.floor(samples + 0.5)), k, side="right") / samples.size
    return float(np.max(np.abs(emp - pdtr(k, lam))))


def noise_section() -> list[str]:
    n = 2_000_000
    rng = np.random.default_rng(1)
    t_zig, z_ref = _best(lambda: rng.standard_normal(n, dtype=np.float32), repeats=3)
    t_lut, z = _best(lambda: normal_draws(rng, (n,)), repeats=3)
    table = gaussian_table().astype(float)
    lines = [
        "### Noise generators: error and time",
        "",
        f"Normal variates, {n} draws: numpy Ziggurat {t_zig * 1e3:.1f} ms; the 2^16-entry quantile table "
        f"{t_lut * 1e3:.1f} ms. Table: variance {np.mean(table**2):.6f}, excess kurtosis "
        f"{np.mean(table**4) - 3:.4f} (exact 0), tails cut at +/-{table.max():.2f} sigma; "
        f"sample variance {float(np.var(z)):.4f} vs Ziggurat {float(np.var(z_ref)):.4f}.",
        "",
        f"Shot noise for lambda >= LAMBDA_EXACT (= {LAMBDA_EXACT:.0f} e-): Gaussian with the Cornish-Fisher "
        "skew term against exact Poisson draws; Kolmogorov distance to the Poisson CDF after rounding to "
        "whole electrons, 1e6 samples (sampling noise alone ~1e-3):",
        "",
        "| lambda (e-) | numpy Poisson KS | ms / 1e6 | Gaussian + CF KS | ms / 1e6 | plain Gaussian KS |",
        "|---|---|---|---|---|---|",
    ]
    m = 1_000_000
    for lam in (20.0, 50.0, 200.0, 1000.0, 10000.0):
        t_p, exact = _best(lambda la=lam: rng.poisson(la, m), repeats=3)

        def cf(la: float = lam) -> np.ndarray:
            zz = normal_draws(rng, (m,)).astype(np.float64)
            return la + math.sqrt(la) * zz + (zz * zz - 1.0) / 6.0

        t_c, approx = _best(cf, repeats=3)
        plain = lam + math.sqrt(lam) * normal_draws(rng, (m,)).astype(np.float64)
        lines.append(
            f"| {lam:.0f} | {_ks_poisson(exact.astype(float), lam):.1e} | {t_p * 1e3:.1f} | "
            f"{_ks_poisson(approx, lam):.1e} | {t_c * 1e3:.1f} | {_ks_poisson(plain, lam):.1e} |"
        )
    return lines


def capture_section() -> list[str]:
    from gonio.config import load_config
    from sim.camera import SimCamera
    from sim.clock import SimClock

    lines = [
        "### Whole captures of the shipped scenes (render + sensor + encode, 640 x 480)",
        "",
        "| config | output | ms per capture (CPU) |",
        "|---|---|---|",
    ]
    for name in ("sim-sandpaper", "sim-wallpaper", "sim-very-rough", "sim-slightly-rough"):
        cfg = load_config(HERE.parent / "configs" / f"{name}.toml")
        angle = [30.0]
        cam = SimCamera(cfg.scene, cfg.camera, lambda a=angle: a[0], SimClock())
        cam.capture()
        t, _ = _best(cam.capture, repeats=5)
        lines.append(f"| {name} | {cfg.scene.sensor.output} | {t * 1e3:.1f} |")
    return lines


FRAME_MS: list[float] = []  # total ms per frame of the frame-time table (filled by its section)
EDGE: dict[str, float] = {}  # edge error per method (filled by the edge section)


def main() -> tuple[str, list[dict]]:
    """The benchmark's Markdown section and its figures."""
    FRAME_MS.clear()
    EDGE.clear()
    t0 = time.perf_counter()
    lines = ["## Simulated camera: rendering, sensor and noise (`bench/bench_render.py`)", ""]
    lines += frame_time_section() + [""] + capture_section() + [""] + edge_section() + [""] + noise_section()
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    lines += ["", f"Benchmark wall time {time.perf_counter() - t0:.1f} s; best-of-N CPU timings, "
              f"python {sys.version.split()[0]}, numpy {np.__version__}; load average during the run "
              f"{load} on {len(os.sched_getaffinity(0))} cores (other load inflates even CPU time "
              "through shared caches and memory bandwidth)."]
    figs = [
        figure("frame time, 1920x1080", (min(FRAME_MS), max(FRAME_MS)), "ms",
               "render (sample bounding box, analytic edges) + sensor model of one 12-bit frame, best of "
               "repeats, over the 12 cases of the frame-time table (sample size, texture, angle)",
               "< 30 ms", max(FRAME_MS) < 30.0),
        figure("analytic edge error", EDGE["analytic"], "",
               "max |value - exact coverage| of the two edge columns relative to the sample level "
               "(exact coverage with mpmath, 50 digits)"),
        figure("64x64 supersampling edge error", EDGE["supersample 64"], "",
               "the same error for the point-sampling baseline at 64 x 64 sub-pixels"),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("render", result, HERE / "results")
    print(result[0])
