"""Windows of 8-bit frames below analysis.radiometry.assumed.DARK_CODE are named in one warning
(the assumed curve's inverse reads them up to +0.3 % high); brighter ones, and 16-bit frames, not."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.config import AnalysisConfig
from analysis.models import evaluate
from analysis.pipeline import analyze
from analysis.radiometry.assumed import DARK_CODE, dark_code_warning, window_code
from sim.encode import srgb_decode, srgb_encode

ANGLES = np.arange(0.0, 91.0, 5.0)


def _cfg() -> AnalysisConfig:
    return AnalysisConfig.model_validate(
        {"models": ["vh-rough"], "window": {"margin_px": 3, "min_pixels": 40}}
    )


def _levels(peak: float):
    def levels(theta: np.ndarray) -> np.ndarray:
        return peak * evaluate("vh-rough", theta, slope=0.55) / evaluate("vh-rough", 0.0, slope=0.55)

    return levels


def _dark_lines(result) -> list[str]:
    return [w for w in result.warnings if w.startswith("8-bit windows below code")]


def test_window_code_is_the_srgb_forward_curve() -> None:
    """window_code against the simulator's own encoder (sim.encode), which rounds it."""
    levels = np.linspace(0.0, 0.05, 400)
    codes = np.array([window_code(float(x), "srgb", 2.2) for x in levels])
    assert np.array_equal(np.rint(codes).astype(np.uint8), srgb_encode(levels))
    centres = srgb_decode(np.arange(256))  # code -> linear level at the code's centre
    assert np.allclose([window_code(float(x), "srgb", 2.2) for x in centres], np.arange(256), atol=1e-9)
    assert window_code(0.01, "lut", 2.2) is None
    assert window_code(0.01, "gamma", 2.2) == pytest.approx(255 * 0.01 ** (1 / 2.2))


def test_dark_code_warning_names_only_dark_angles() -> None:
    line = dark_code_warning({70.0: 6.2, 65.0: DARK_CODE, 80.0: 5.0})
    assert line is not None and "70 deg (code 6.2)" in line and "80 deg (code 5.0)" in line
    assert "65 deg" not in line
    assert dark_code_warning({0.0: 200.0, 85.0: 8.5}) is None


def test_srgb8_session_warns_at_its_dark_valid_angles(tmp_path, synth) -> None:
    recs = synth.make_session(tmp_path / "s8", _levels(0.3), fmt="srgb8", seed=3, noise=0.0003)
    result = analyze(recs, _cfg(), {"id": "s8"})
    lines = _dark_lines(result)
    valid = {m.angle_deg for m in result.measurements if m.valid}
    # expected independently: the rendered level's code (the synthetic frames' exposure is 0.01 s)
    level = dict(zip(ANGLES, _levels(0.3)(ANGLES), strict=True))
    dark = sorted(a for a in valid if window_code(level[a], "srgb", 2.2) < DARK_CODE - 0.3)
    bright = sorted(a for a in valid if window_code(level[a], "srgb", 2.2) > DARK_CODE + 0.3)
    assert dark, "the scene must reach the dark codes for this test to mean anything"
    assert len(lines) == 1
    for a in dark:
        assert f" {a:g} deg (code" in lines[0]
    for a in bright:
        assert f" {a:g} deg (code" not in lines[0]


def test_bright_srgb8_and_png16_sessions_do_not_warn(tmp_path, synth) -> None:
    bright = synth.make_session(
        tmp_path / "b8", _levels(0.9), angles=np.arange(0.0, 41.0, 5.0), fmt="srgb8", seed=4
    )
    assert not _dark_lines(analyze(bright, _cfg(), {"id": "b8"}))
    deep = synth.make_session(tmp_path / "p16", _levels(0.5), fmt="png16", seed=3)
    assert not _dark_lines(analyze(deep, _cfg(), {"id": "p16"}))
