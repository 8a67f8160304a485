"""Synthetic sessions for the analysis tests: frames of a bright rectangle W cos(theta) wide whose
level follows a registry model, with shot/read noise, a texture and a background, written as real
PNG/TIFF/DNG files, plus the plain frame records the pipeline takes."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest


def render(
    theta_deg: float,
    level: float,
    rng: np.random.Generator,
    shape: tuple[int, int] = (120, 160),
    width_px: float = 140.0,
    height_px: float = 90.0,
    texture: float = 0.05,
    background: float = 0.002,
    noise: float = 0.003,
) -> np.ndarray:
    """Linear signal (full-scale units) of the rectangle at theta, anti-aliased in x."""
    h, w = shape
    half = 0.5 * width_px * max(np.cos(np.radians(theta_deg)), 0.0)
    cx = w / 2
    x = np.arange(w)
    cover = np.clip(np.minimum(x + 1, cx + half) - np.maximum(x, cx - half), 0.0, 1.0)
    y = np.arange(h)
    rows = ((y + 0.5 >= h / 2 - height_px / 2) & (y + 0.5 < h / 2 + height_px / 2)).astype(float)
    # the texture is a fixed property of the sample: drawn in sample columns, compressed by cos(theta)
    tex_rng = np.random.default_rng(1234)
    grain = 1.0 + texture * tex_rng.standard_normal((h, int(np.ceil(width_px))))
    u = (x + 0.5 - (cx - half)) / max(2 * half, 1e-9)
    tex = grain[:, np.clip((u * width_px).astype(int), 0, grain.shape[1] - 1)]
    cov = rows[:, None] * cover[None, :]
    sig = background * (1.0 - cov) + level * tex * cov  # the background only where the sample is not
    return sig + noise * rng.standard_normal((h, w))


def write_png16(path: Path, signal: np.ndarray, black: int = 64, white: int = 4095) -> dict[str, Any]:
    import cv2

    codes = np.clip(np.round(black + signal * (white - black)), 0, white).astype(np.uint16)
    assert cv2.imwrite(str(path), codes)
    return {"pixel_format": "linear16", "black_level": black, "white_level": white}


def write_srgb8(path: Path, signal: np.ndarray) -> dict[str, Any]:
    import cv2

    v = np.clip(signal, 0.0, 1.0)
    enc = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    codes = np.clip(np.round(enc * 255), 0, 255).astype(np.uint8)
    assert cv2.imwrite(str(path), codes)
    return {"pixel_format": "srgb8"}


def write_dng(path: Path, signal: np.ndarray, black: int = 256, white: int = 16383) -> dict[str, Any]:
    """A Bayer RGGB DNG (pidng) with the given levels."""
    from pidng.core import RAW2DNG, DNGTags, Tag
    from pidng.defs import CFAPattern, PhotometricInterpretation

    codes = np.clip(np.round(black + signal * (white - black)), 0, white).astype(np.uint16)
    h, w = codes.shape
    t = DNGTags()
    t.set(Tag.ImageWidth, w)
    t.set(Tag.ImageLength, h)
    t.set(Tag.TileWidth, w)
    t.set(Tag.TileLength, h)
    t.set(Tag.BitsPerSample, 16)
    t.set(Tag.SamplesPerPixel, 1)
    t.set(Tag.Orientation, 1)
    t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    t.set(Tag.CFARepeatPatternDim, [2, 2])
    t.set(Tag.CFAPattern, CFAPattern.RGGB)
    t.set(Tag.BlackLevel, black)
    t.set(Tag.WhiteLevel, white)
    t.set(Tag.ColorMatrix1, [[1, 1], [0, 1], [0, 1], [0, 1], [1, 1], [0, 1], [0, 1], [0, 1], [1, 1]])
    t.set(Tag.AsShotNeutral, [[1, 1], [1, 1], [1, 1]])
    t.set(Tag.CalibrationIlluminant1, 21)
    t.set(Tag.DNGVersion, [1, 4, 0, 0])
    t.set(Tag.DNGBackwardVersion, [1, 2, 0, 0])
    t.set(Tag.Make, "goniorig")
    t.set(Tag.Model, "synthetic")
    t.set(Tag.PreviewColorSpace, 2)
    r = RAW2DNG()
    r.options(t, path="", compress=False)
    r.convert(codes, filename=str(path.with_suffix("")))
    return {"pixel_format": "raw", "black_level": black, "white_level": white}


def make_session(
    tmp: Path,
    levels: Callable[[np.ndarray], np.ndarray],
    angles: np.ndarray | None = None,
    frames_per_angle: int = 1,
    fmt: str = "png16",
    seed: int = 0,
    exposure: Callable[[float], float] = lambda a: 0.01,
    return_sweep: bool = False,
    drift_per_s: float = 0.0,
    dark: int = 0,
    **render_kw: Any,
) -> list[dict[str, Any]]:
    """Write frames for every angle and return manifest-like records (with absolute `path`).

    levels(theta_deg array) gives the sample's signal at exposure 0.01 s; a frame at exposure t
    carries levels * t / 0.01 times the light's drift exp(drift_per_s * t_clock)."""
    if angles is None:
        angles = np.arange(0.0, 91.0, 5.0)
    rng = np.random.default_rng(seed)
    tmp.mkdir(parents=True, exist_ok=True)
    plan: list[tuple[float, str, str]] = [(float(a), "forward", "light") for a in angles]
    if return_sweep:
        plan += [(float(a), "return", "light") for a in angles[::-1]]
    plan = [(0.0, "forward", "dark")] * (1 if dark else 0) + plan
    recs = []
    clock = 0.0
    base = np.asarray(levels(np.asarray(angles, dtype=float)), dtype=float)
    lookup = {float(a): float(v) for a, v in zip(angles, base, strict=True)}
    for step, (a, sweep, kind) in enumerate(plan):
        reps = dark if kind == "dark" else frames_per_angle
        for rep in range(reps):
            t_exp = exposure(a)
            clock += 1.0
            light = 0.0 if kind == "dark" else lookup[a] * t_exp / 0.01 * np.exp(drift_per_s * clock)
            sig = render(a, light, rng, **render_kw)
            suffix = {"png16": ".png", "tiff16": ".tiff", "srgb8": ".png", "dng": ".dng"}[fmt]
            path = tmp / f"f{step:03d}_{rep}{suffix}"
            if fmt in ("png16", "tiff16"):
                meta = write_png16(path, sig)
            elif fmt == "srgb8":
                meta = write_srgb8(path, sig)
            else:
                meta = write_dng(path, sig)
            recs.append(
                {
                    "step": step,
                    "repeat": rep,
                    "angle_deg": a,
                    "measured_deg": a,
                    "kind": kind,
                    "sweep": sweep,
                    "exposure_s": t_exp,
                    "gain": 1.0,
                    "t_start": clock,
                    "t_end": clock + t_exp,
                    "path": str(path),
                    "meta": meta,
                }
            )
    return recs


def noisy_curve(
    model: str, angles: np.ndarray, truth: dict[str, float], rel: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(y, sd): the model's co-located curve at `angles` (deg) normalised at the first angle, with
    Gaussian noise sd = rel (0.15 + f) of `seed`, divided by the noisy first value (bench_fit's data)."""
    from analysis.models import evaluate

    f = evaluate(model, angles, **truth)
    f = f / f[0]
    sd = rel * (0.15 + f)
    y = f + np.random.default_rng(seed).normal(0.0, sd)
    return y / y[0], sd / y[0]


@pytest.fixture(scope="session")
def synth() -> SimpleNamespace:
    """The helpers of this module (test modules cannot import conftest under importlib mode)."""
    return SimpleNamespace(
        render=render,
        write_png16=write_png16,
        write_srgb8=write_srgb8,
        write_dng=write_dng,
        make_session=make_session,
        noisy_curve=noisy_curve,
    )


REPO = Path(__file__).resolve().parents[2]


def _capture_scene(config: str, out: Path, overrides: list[str]) -> Path:
    """Record a session of `configs/<config>` with `overrides` on the simulated rig into `out`."""
    from gonio.backends import capture_config
    from gonio.config import load_config

    result = capture_config(load_config(REPO / "configs" / config, overrides), out)
    assert result.status == "complete", result.reason
    return out


@pytest.fixture(scope="session")
def capture_scene() -> Callable[[str, Path, list[str]], Path]:
    """capture_scene(config, out, overrides) -> session folder (a complete simulated capture)."""
    return _capture_scene
