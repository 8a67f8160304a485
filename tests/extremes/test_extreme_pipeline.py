"""The whole analysis (`analysis.pipeline.analyze`) on sessions that hold no usable angle (issue 6):
every frame saturated, every frame black (at the ADC floor, and at the black level as with a lens
cap on), and only one angle usable. Frames are real 16-bit PNG files with linear16 metadata.

Each run must end in a clean report: report.json without NaN/Infinity, every angle invalid with
a reason that names the cause, no fit invented from nothing, and warnings that say why.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from analysis.config import AnalysisConfig
from analysis.pipeline import analyze
from analysis.report import write_report

BLACK, WHITE = 64, 4095
META = {"pixel_format": "linear16", "black_level": BLACK, "white_level": WHITE}
SHAPE = (96, 128)
ANGLES = np.arange(0.0, 91.0, 5.0)
EXPOSURE = 0.01


def lit_sample(theta: float, level: float = 0.4, seed: int = 0) -> np.ndarray:
    """12-bit codes of a lit rectangle 100 cos(theta) px wide on a dim background, with noise."""
    h, w = SHAPE
    half = 50.0 * max(math.cos(math.radians(theta)), 0.0)
    x, y = np.arange(w) + 0.5, np.arange(h) + 0.5
    inside = (np.abs(x - w / 2) < half)[None, :] & (np.abs(y - h / 2) < 35)[:, None]
    sig = np.where(inside, level, 0.01) + 0.002 * np.random.default_rng(seed).standard_normal(SHAPE)
    return np.clip(np.round(BLACK + sig * (WHITE - BLACK)), 0, WHITE).astype(np.uint16)


def write_session(tmp: Path, codes_at: Callable[[float, int], np.ndarray]) -> list[dict[str, Any]]:
    import cv2

    tmp.mkdir(parents=True, exist_ok=True)
    recs = []
    for step, a in enumerate(ANGLES):
        path = tmp / f"f{step:03d}.png"
        assert cv2.imwrite(str(path), codes_at(float(a), step))
        recs.append({"step": step, "repeat": 0, "angle_deg": float(a), "measured_deg": float(a),
                     "kind": "light", "sweep": "forward", "exposure_s": EXPOSURE, "gain": 1.0,
                     "t_start": float(step), "t_end": float(step) + EXPOSURE, "path": str(path),
                     "meta": dict(META)})
    return recs


def run(tmp: Path, codes_at: Callable[[float, int], np.ndarray]) -> tuple[Any, dict[str, Any]]:
    recs = write_session(tmp / "session", codes_at)
    cfg = AnalysisConfig.model_validate({"window": {"margin_px": 3, "min_pixels": 40}})
    rep = write_report(analyze(recs, cfg, {"id": tmp.name, "frames": recs}, None), tmp / "out", html=False)
    assert rep.json_path is not None and rep.html_path is None

    def reject(token: str) -> None:
        raise AssertionError(f"{token} in report.json")

    data = json.loads(rep.json_path.read_text(), parse_constant=reject)
    json.dumps(rep.data, allow_nan=False)
    return rep, data


def assert_nothing_usable(rep: Any, data: dict[str, Any], cause: str) -> None:
    assert len(rep.measurements) == ANGLES.size
    for m in rep.measurements:
        assert not m.valid and m.reason, m
        assert cause in m.reason, (m.angle_deg, m.reason)
        for v in (m.radiance, m.radiance_stderr, m.normalized, m.stderr, m.stderr_with_reference):
            assert math.isfinite(v)
    assert rep.fits == {} and rep.best_model is None
    assert not data["fits"] and data["best_model"] is None
    text = " | ".join(rep.warnings)
    assert "only 0 valid angle(s): nothing fitted" in text
    assert f"{ANGLES.size} angle(s) left out of the fits" in text
    assert cause in text


def test_all_saturated_session(tmp_path: Path) -> None:
    rep, data = run(tmp_path, lambda a, i: np.full(SHAPE, WHITE, dtype=np.uint16))
    assert_nothing_usable(rep, data, "saturated")
    assert "sample not found" in " | ".join(rep.warnings)


def test_all_black_session_at_the_adc_floor(tmp_path: Path) -> None:
    rep, data = run(tmp_path, lambda a, i: np.zeros(SHAPE, dtype=np.uint16))
    assert_nothing_usable(rep, data, "sensor floor")


def test_lens_cap_session_at_the_black_level(tmp_path: Path) -> None:
    """Codes exactly at the black level with read noise: nothing clipped, nothing to find."""
    def cap(a: float, i: int) -> np.ndarray:
        noise = np.random.default_rng(i).normal(0.0, 2.0, SHAPE)
        return np.clip(np.round(BLACK + noise), 0, WHITE).astype(np.uint16)

    rep, data = run(tmp_path, cap)
    assert_nothing_usable(rep, data, "sample not found")
    assert "low contrast" in " | ".join(rep.warnings) or "uniform" in " | ".join(rep.warnings)


def test_a_single_usable_angle_fits_nothing_and_says_so(tmp_path: Path) -> None:
    """Every angle but 30 deg saturated (the light was far too bright and only one exposure
    happened to be right): the sample outline is found, one angle is valid, nothing is fitted."""
    def codes(a: float, i: int) -> np.ndarray:
        return lit_sample(a, level=0.4 if a == 30.0 else 3.0, seed=i)

    rep, data = run(tmp_path, codes)
    valid = [m for m in rep.measurements if m.valid]
    assert [m.angle_deg for m in valid] == [30.0]
    assert valid[0].radiance == pytest.approx(0.4 / EXPOSURE, rel=0.02)
    for m in rep.measurements:
        if m.angle_deg not in (30.0, 90.0):
            assert m.reason.startswith("clipped"), (m.angle_deg, m.reason)
        assert all(math.isfinite(v) for v in (m.normalized, m.stderr, m.stderr_with_reference))
    assert rep.fits == {} and rep.best_model is None and not data["fits"]
    assert "only 1 valid angle(s): nothing fitted" in " | ".join(rep.warnings)
