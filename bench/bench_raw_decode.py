"""RAW decode for the analysis: validation, full read and window-only read against LibRaw's unpack.

Inputs: 3 synthetic 4000 x 3000 (12 MP) Bayer DNGs (RGGB, 16-bit, black 64, white 4095, a smooth
scene plus noise) written with `sim.encode.encode_dng` into a temporary folder and read from the
page cache. Per file, median over files and repeats:
- unpack: `rawpy.imread` + `raw_image_visible` (the floor every RAW read pays);
- validate: `analysis.raw_validate.validate_mosaic` on LibRaw's buffer (what every decode adds);
- read_raw_cfa: the full-frame linear CFA (auto window mode needs the whole frame);
- read_raw_box: the window-only read a fixed window uses (1000 x 1000 box), whole mosaic validated;
- raw_window_mean: the RAW window mean (1000 x 1000).
Then the knob MOSTLY_BLACK (0.9): noisy dark frames (black 64 + Gaussian read noise sigma DN,
rounded) must pass, zero-filled ones must not; the refused fraction of 200 dark frames per sigma.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402  (bench/figures.py)

H, W = 3000, 4000
N_FILES = 3
BOX = (1500, 1000, 2500, 2000)
SIGMAS = (0.2, 0.3, 0.5, 1, 2, 5)


def _files(folder: Path) -> list[Path]:
    from sim.encode import encode_dng

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    scene = 64 + 1500 + 800 * np.sin(xx / 97.0) * np.cos(yy / 61.0)
    out = []
    for i in range(N_FILES):
        raw = np.clip(scene + rng.normal(0, 20, (H, W)), 0, 4095).astype(np.uint16)
        path = folder / f"f{i}.dng"
        path.write_bytes(encode_dng(raw, black_level=64, white_level=4095, cfa_pattern="RGGB"))
        out.append(path)
    return out


def _time(fn: object, paths: list[Path], repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        for p in paths:
            t0 = time.perf_counter()
            fn(p)  # type: ignore[operator]
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _dark_refusals(sigma: float, n: int = 200) -> float:
    from analysis.raw_validate import InvalidRawError, validate_mosaic

    rng = np.random.default_rng(int(sigma * 1000))
    refused = 0
    for _ in range(n):
        dark = np.clip(np.round(64 + rng.normal(0, sigma, (96, 128))), 0, 4095).astype(np.uint16)
        try:
            validate_mosaic(dark, 64.0, 4095, "dark")
        except InvalidRawError:
            refused += 1
    return refused / n


def main() -> tuple[str, list[dict]]:
    """Run; the Markdown section and its figures (bench/figures.py)."""
    import platform

    import rawpy

    from analysis.frames import read_raw_box, read_raw_cfa
    from analysis.raw_validate import MOSTLY_BLACK, phase_black, validate_mosaic
    from analysis.raw_window import raw_window_mean

    with tempfile.TemporaryDirectory() as tmp:
        paths = _files(Path(tmp))

        def unpack(p: Path) -> None:
            with rawpy.imread(str(p)) as raw:
                raw.raw_image_visible  # noqa: B018 (the unpack)

        opened = [rawpy.imread(str(p)) for p in paths]
        views = {p: (r, r.raw_image_visible) for p, r in zip(paths, opened, strict=True)}

        def validate(p: Path) -> None:
            r, v = views[p]
            sizes = r.sizes
            tile = phase_black(r.raw_pattern, r.black_level_per_channel, sizes.top_margin, sizes.left_margin)
            validate_mosaic(v, tile, r.white_level, p.name)

        t = {
            "unpack": _time(unpack, paths),
            "validate": _time(validate, paths),
            "read_raw_cfa": _time(read_raw_cfa, paths),
            "read_raw_box": _time(lambda p: read_raw_box(p, BOX), paths),
            "raw_window_mean": _time(lambda p: raw_window_mean(p, (BOX[0], BOX[1], 1000, 1000)), paths),
        }
        for r in opened:
            r.close()
    u = t["unpack"]
    targets = {"validate": 0.25, "read_raw_cfa": 2.0, "read_raw_box": 1.5, "raw_window_mean": 1.5}
    lines = [
        "## RAW decode for the analysis (validation, full and window-only reads)",
        "",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, rawpy {rawpy.__version__}. "
        f"Inputs: {N_FILES} synthetic {W}x{H} (12 MP) Bayer DNGs (sim.encode), page cache; median per file. "
        "Timings on a shared 2-core machine are upper bounds.",
        "",
        "| step | time [ms] | / unpack | target | met |",
        "|---|---|---|---|---|",
        f"| unpack (LibRaw, the floor) | {1e3 * u:.1f} | 1.00 | - | - |",
    ]
    for name in ("validate", "read_raw_cfa", "read_raw_box", "raw_window_mean"):
        ratio = t[name] / u
        goal = targets[name]
        met = "yes" if ratio <= goal else "NO"
        lines.append(f"| {name} | {1e3 * t[name]:.1f} | {ratio:.2f} | <= {goal:g} | {met} |")
    figs = [
        figure(f"RAW {name} time / LibRaw unpack", t[name] / u, "x",
               f"median wall time of {what} on a {W}x{H} (12 MP) synthetic DNG divided by that of "
               "rawpy.imread + raw_image_visible (the unpack every RAW read pays)",
               f"<= {targets[name]:g}", t[name] / u <= targets[name])
        for name, what in (
            ("validate", "analysis.raw_validate.validate_mosaic"),
            ("read_raw_cfa", "the full-frame linear CFA read (analysis.frames.read_raw_cfa)"),
            ("read_raw_box", "the window-only read of a 1000 x 1000 box (analysis.frames.read_raw_box)"),
            ("raw_window_mean", "the RAW window mean of a 1000 x 1000 box (analysis.raw_window)"),
        )
    ]
    refused = {s: _dark_refusals(s) for s in SIGMAS}
    wrong = sum(refused[s] != (1.0 if s <= 0.3 else 0.0) for s in SIGMAS)
    figs.append(
        figure("MOSTLY_BLACK misjudged dark-frame sets", wrong, f"of {len(SIGMAS)}",
               "read-noise levels (0.2-5 DN, 200 dark frames each) whose refused fraction is not the "
               "expected one (1 for sigma <= 0.3 DN, like a zero-filled frame; 0 for sigma >= 0.5 DN)",
               "0", wrong == 0)
    )
    lines += [
        "",
        f"MOSTLY_BLACK = {MOSTLY_BLACK:g}: a noisy dark frame (black 64 DN + Gaussian read noise, rounded) "
        "has P(v <= black) = Phi(0.5 / sigma); refused fraction of 200 dark frames (96x128) per sigma "
        "(expected: 0 for sigma >= 0.5 DN, where Phi = 0.84; 1 for sigma <= 0.3 DN, where Phi = 0.95, "
        "as for a zero-filled frame):",
        "",
        "| read noise sigma [DN] | 0.2 | 0.3 | 0.5 | 1 | 2 | 5 |",
        "|---|---|---|---|---|---|---|",
        "| refused fraction | " + " | ".join(f"{refused[s]:.2f}" for s in SIGMAS) + " |",
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("raw_decode", result, HERE / "results")
    print(result[0])
