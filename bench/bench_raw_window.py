"""RAW window mean: our CFA path against `rawpy.postprocess` + averaging and against LibRaw's unpack alone.

Inputs: 24 MP (6000 x 4000) Bayer DNGs (RGGB, 16-bit container, per-position black levels) written
with pidng into a temporary folder; each method reads the same files (all in the page cache).
Methods, per file:
- ours: `analysis.raw_window.raw_window_mean(path, window)` (open, unpack, window-only sums);
- unpack: `rawpy.imread(path)` + `raw.unpack()` (the physical floor of this step);
- postprocess: `rawpy.imread(path).postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16)`
  then the mean of the window (the baseline: a full demosaic for one number);
- postprocess half_size: the same with `half_size=True` (LibRaw's cheap 2x2 binning).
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

from figures import figure, save  # noqa: E402

H, W = 4000, 6000
N_FILES = 4
WINDOWS = {"1000x1000 centre": (2500, 1500, 1000, 1000), "3000x2000 centre": (1500, 1000, 3000, 2000)}


def _write_dng(path: Path, raw: np.ndarray, black=(60, 62, 64, 66), white=4095) -> None:
    from pidng.core import RAW2DNG, DNGTags, Tag
    from pidng.defs import (
        CalibrationIlluminant,
        CFAPattern,
        DNGVersion,
        Orientation,
        PhotometricInterpretation,
    )

    h, w = raw.shape
    t = DNGTags()
    for tag, value in [
        (Tag.ImageWidth, w), (Tag.ImageLength, h), (Tag.TileWidth, w), (Tag.TileLength, h),
        (Tag.Orientation, Orientation.Horizontal),
        (Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array),
        (Tag.SamplesPerPixel, 1), (Tag.BitsPerSample, 16), (Tag.CFARepeatPatternDim, [2, 2]),
        (Tag.CFAPattern, CFAPattern.RGGB), (Tag.BlackLevelRepeatDim, [2, 2]), (Tag.BlackLevel, list(black)),
        (Tag.WhiteLevel, white),
        (Tag.ColorMatrix1, [[1, 1], [0, 1], [0, 1], [0, 1], [1, 1], [0, 1], [0, 1], [0, 1], [1, 1]]),
        (Tag.CalibrationIlluminant1, CalibrationIlluminant.D65),
        (Tag.AsShotNeutral, [[1, 1], [1, 1], [1, 1]]),
        (Tag.Make, "goniorig"), (Tag.Model, "bench"), (Tag.DNGVersion, DNGVersion.V1_4),
        (Tag.DNGBackwardVersion, DNGVersion.V1_2),
    ]:
        t.set(tag, value)
    writer = RAW2DNG()
    writer.options(t, path="", compress=False)
    writer.convert(raw, filename=str(path.with_suffix("")))


def _make_files(folder: Path) -> list[Path]:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    base = 1200.0 + 600.0 * np.sin(xx / 311.0) * np.cos(yy / 197.0)
    blk = np.array([[60, 62], [64, 66]], np.float32)[np.arange(H)[:, None] % 2, np.arange(W)[None, :] % 2]
    paths = []
    for i in range(N_FILES):
        frame = base * (1.0 - 0.15 * i) + blk + rng.normal(0.0, 6.0, (H, W)).astype(np.float32)
        raw = np.clip(frame, 0, 4095).round().astype(np.uint16)
        path = folder / f"frame_{i:02d}.dng"
        _write_dng(path, raw)
        paths.append(path)
    return paths


def _machine() -> str:
    import os
    import platform

    import rawpy

    libraw = ".".join(map(str, rawpy.libraw_version))
    return (
        f"Machine: {platform.machine()}, {len(os.sched_getaffinity(0))} cores, Python "
        f"{platform.python_version()}, rawpy {rawpy.__version__} (LibRaw {libraw})."
    )


def _time(fn, paths, repeats: int) -> float:
    """Median wall time per file over `repeats` passes over all files [s]."""
    per = []
    for _ in range(repeats):
        for p in paths:
            t0 = time.perf_counter()
            fn(p)
            per.append(time.perf_counter() - t0)
    return statistics.median(per)


def main() -> tuple[str, list[dict]]:
    import rawpy

    from analysis.raw_window import raw_window_mean, raw_window_reference

    def unpack(p: Path) -> None:
        with rawpy.imread(str(p)) as raw:
            raw.unpack()

    def postprocess_mean(p: Path, window, half: bool = False) -> float:
        x, y, w, h = window
        with rawpy.imread(str(p)) as raw:
            img = raw.postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16, half_size=half)
        if half:
            x, y, w, h = x // 2, y // 2, w // 2, h // 2
        return float(img[y : y + h, x : x + w].mean(dtype=np.float64))

    lines = [
        "## RAW window mean (no demosaicing)",
        "",
        _machine(),
        "",
        f"Inputs: {N_FILES} synthetic {W}x{H} (24 MP) Bayer DNGs (RGGB, 16-bit, per-position black "
        "60/62/64/66, white 4095) written with pidng into a temporary folder and read from the page cache. "
        "Time per file, median over all files and repeats. Baselines measured in the same run: LibRaw's "
        "`unpack()` alone (the floor) and linear `postprocess()` then averaging the window.",
        "",
        "| window | ours [ms] | unpack alone [ms] | ours / unpack | postprocess + mean [ms] | "
        "speed-up vs postprocess | half_size postprocess [ms] | max error vs full decode [DN] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    speedup, ratio = [], []
    with tempfile.TemporaryDirectory() as tmp:
        paths = _make_files(Path(tmp))
        for p in paths[:1]:  # warm the page cache and the libraries
            unpack(p)
        t_unpack = _time(unpack, paths, 5)
        t_pp_by = {}
        for label, window in WINDOWS.items():
            t_ours = _time(lambda p, w=window: raw_window_mean(p, w), paths, 5)
            if "full" not in t_pp_by:
                t_pp_by["full"] = _time(lambda p, w=window: postprocess_mean(p, w), paths[:2], 1)
                t_pp_by["half"] = _time(lambda p, w=window: postprocess_mean(p, w, True), paths, 1)
            err = 0.0
            for p in paths[:2]:
                ours = raw_window_mean(p, window).channel_dn
                ref = raw_window_reference(p, window)
                err = max(err, max(abs(ours[c] - ref[c]) for c in ref))
            speedup.append(t_pp_by["full"] / t_ours)
            ratio.append(t_ours / t_unpack)
            lines.append(
                f"| {label} | {t_ours * 1e3:.0f} | {t_unpack * 1e3:.0f} | {t_ours / t_unpack:.2f} | "
                f"{t_pp_by['full'] * 1e3:.0f} | {t_pp_by['full'] / t_ours:.1f}x | "
                f"{t_pp_by['half'] * 1e3:.0f} | {err:.1e} |"
            )
    lines += [
        "",
        "Targets (issue 6): at least 5x faster than postprocess + averaging, and within 1.5x of the unpack "
        "alone. The window mean touches only the window's pixels (strided per CFA phase), so its cost "
        "beyond the unpack grows with the window area, not with the frame.",
    ]
    figs = [
        figure("RAW window mean vs postprocess + mean, 24 MP DNG", (min(speedup), max(speedup)), "x faster",
               "time of rawpy.postprocess() (linear, 16-bit) and averaging the window over the time of "
               "our CFA window mean, per file, median, over the window sizes of the table",
               ">= 5x", min(speedup) >= 5.0),
        figure("RAW window mean vs LibRaw unpack alone", (min(ratio), max(ratio)), "x unpack",
               "our time per file over LibRaw's unpack() alone (the floor)", "<= 1.5x", max(ratio) <= 1.5),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("raw_window", result, HERE / "results")
    print(result[0])
