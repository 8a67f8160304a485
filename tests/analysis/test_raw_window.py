"""The RAW window mean (no demosaicing) against a full decode of the same DNG files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rawpy
from pidng.core import RAW2DNG, DNGTags, Tag
from pidng.defs import CalibrationIlluminant, CFAPattern, DNGVersion, Orientation, PhotometricInterpretation

from analysis.raw_validate import InvalidRawError
from analysis.raw_window import raw_window_mean, raw_window_reference


def write_dng(path: Path, raw: np.ndarray, black=(60, 62, 64, 66), white=4095, pattern=CFAPattern.RGGB):
    """A Bayer DNG (16-bit container) with per-position black levels (2x2 BlackLevelRepeatDim)."""
    h, w = raw.shape
    t = DNGTags()
    t.set(Tag.ImageWidth, w)
    t.set(Tag.ImageLength, h)
    t.set(Tag.TileWidth, w)
    t.set(Tag.TileLength, h)
    t.set(Tag.Orientation, Orientation.Horizontal)
    t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    t.set(Tag.SamplesPerPixel, 1)
    t.set(Tag.BitsPerSample, 16)
    t.set(Tag.CFARepeatPatternDim, [2, 2])
    t.set(Tag.CFAPattern, pattern)
    t.set(Tag.BlackLevelRepeatDim, [2, 2])
    t.set(Tag.BlackLevel, list(black))
    t.set(Tag.WhiteLevel, white)
    t.set(Tag.ColorMatrix1, [[1, 1], [0, 1], [0, 1], [0, 1], [1, 1], [0, 1], [0, 1], [0, 1], [1, 1]])
    t.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    t.set(Tag.AsShotNeutral, [[1, 1], [1, 1], [1, 1]])
    t.set(Tag.Make, "goniorig")
    t.set(Tag.Model, "test")
    t.set(Tag.DNGVersion, DNGVersion.V1_4)
    t.set(Tag.DNGBackwardVersion, DNGVersion.V1_2)
    writer = RAW2DNG()
    writer.options(t, path="", compress=False)
    writer.convert(raw.astype(np.uint16), filename=str(path.with_suffix("")))
    return path


def bayer_scene(h: int, w: int, rng: np.random.Generator, black=(60, 62, 64, 66)) -> np.ndarray:
    """Smooth radiance times per-channel gains, plus the black of each CFA position, plus noise."""
    yy, xx = np.mgrid[0:h, 0:w]
    signal = 1500.0 + 800.0 * np.sin(xx / 37.0) * np.cos(yy / 23.0)
    gain = np.array([[0.9, 1.0], [1.05, 0.7]])[yy % 2, xx % 2]
    blk = np.array([[black[0], black[1]], [black[2], black[3]]])[yy % 2, xx % 2]
    return np.clip(signal * gain + blk + rng.normal(0, 5, (h, w)), 0, 4095).round().astype(np.uint16)


@pytest.mark.parametrize("window", [(0, 0, 240, 160), (37, 21, 101, 57), (10, 11, 1, 1), (5, 8, 3, 2)])
@pytest.mark.parametrize("pattern", [CFAPattern.RGGB, CFAPattern.GBRG])
def test_window_mean_equals_full_decode(tmp_path, window, pattern):
    rng = np.random.default_rng(1)
    path = write_dng(tmp_path / "a.dng", bayer_scene(160, 240, rng), pattern=pattern)
    ours = raw_window_mean(path, window)
    ref = raw_window_reference(path, window)
    assert set(ours.channel_dn) == set(ref)
    for c, v in ref.items():
        assert ours.channel_dn[c] == pytest.approx(v, rel=1e-12, abs=1e-9)
    # the plain ("cfa") combination is the mean of all black-subtracted pixels, normalised per channel
    with rawpy.imread(str(path)) as raw:
        full = raw.raw_image_visible.astype(float)
        col = raw.raw_colors_visible.copy()
        black = np.asarray(raw.black_level_per_channel, float)
    x, y, w, h = window
    norm = (full - black[col]) / (4095 - black[col])
    assert ours.mean == pytest.approx(norm[y : y + h, x : x + w].mean(), rel=1e-12)


def test_black_levels_are_per_channel(tmp_path):
    # a frame that is its own black level plus 100 DN everywhere averages to 100 DN in every channel
    black = (60, 62, 64, 66)
    raw = np.array([[black[0], black[1]], [black[2], black[3]]], dtype=np.uint16) + 100
    path = write_dng(tmp_path / "black.dng", np.tile(raw, (40, 50)), black=black)
    res = raw_window_mean(path, (3, 5, 40, 30))
    assert all(v == 100.0 for v in res.channel_dn.values())
    assert res.mean == pytest.approx(np.mean([100 / (4095 - b) for b in black]))
    assert sorted(res.names.values()) == ["B", "G", "G2", "R"]


def test_frame_exactly_at_its_black_levels_is_refused(tmp_path):
    # what a zero-filled file decodes to: every pixel at (not below) its own channel's black
    black = (60, 62, 64, 66)
    raw = np.array([[black[0], black[1]], [black[2], black[3]]], dtype=np.uint16)
    path = write_dng(tmp_path / "black.dng", np.tile(raw, (40, 50)), black=black)
    with pytest.raises(InvalidRawError, match=r"black.dng: 100.0 % of the mosaic at or below the black"):
        raw_window_mean(path, (3, 5, 40, 30))


def test_saturated_pixels_are_left_out_and_counted(tmp_path):
    rng = np.random.default_rng(2)
    raw = bayer_scene(64, 64, rng)
    raw[10:20, 10:20] = 4095  # a clipped highlight: 100 pixels, 25 of each CFA position
    path = write_dng(tmp_path / "sat.dng", raw)
    res = raw_window_mean(path, (0, 0, 64, 64))
    assert sum(res.saturated.values()) == 100
    assert res.saturated_fraction == pytest.approx(100 / 64**2)
    keep = np.ones_like(raw, bool)
    keep[10:20, 10:20] = False
    blk = np.array([[60, 62], [64, 66]])[np.mgrid[0:64, 0:64][0] % 2, np.mgrid[0:64, 0:64][1] % 2]
    red = (np.mgrid[0:64, 0:64][0] % 2 == 0) & (np.mgrid[0:64, 0:64][1] % 2 == 0)
    expected_red = (raw.astype(float) - blk)[red & keep].mean()
    red_index = next(c for c, n in res.names.items() if n == "R")
    assert res.channel_dn[red_index] == pytest.approx(expected_red, rel=1e-12)


def test_fully_saturated_window_is_a_clear_error(tmp_path):
    raw = bayer_scene(32, 32, np.random.default_rng(7))
    raw[:16, :16] = 4095
    path = write_dng(tmp_path / "white.dng", raw)
    with pytest.raises(ValueError, match="saturated everywhere"):
        raw_window_mean(path, (0, 0, 16, 16))


def test_all_black_frame_is_finite_and_near_zero(tmp_path):
    rng = np.random.default_rng(3)
    raw = (64 + rng.normal(0, 2, (48, 48))).round().astype(np.uint16)
    path = write_dng(tmp_path / "dark.dng", raw, black=(64, 64, 64, 64))
    res = raw_window_mean(path)
    assert np.isfinite(res.mean) and abs(res.mean) < 1e-3
    assert all(np.isfinite(v) for v in res.channel_norm.values())


def test_weights_equal_and_named(tmp_path):
    rng = np.random.default_rng(4)
    path = write_dng(tmp_path / "w.dng", bayer_scene(40, 40, rng))
    res = raw_window_mean(path, weights="equal")
    by = {res.names[c]: v for c, v in res.channel_norm.items()}
    assert res.mean == pytest.approx((by["R"] + (by["G"] + by["G2"]) / 2 + by["B"]) / 3)
    res2 = raw_window_mean(path, weights={"G": 1.0, "G2": 1.0})
    assert res2.mean == pytest.approx((by["G"] + by["G2"]) / 2)


def test_bad_window_and_bad_file(tmp_path):
    rng = np.random.default_rng(5)
    path = write_dng(tmp_path / "b.dng", bayer_scene(40, 40, rng))
    with pytest.raises(ValueError, match="outside"):
        raw_window_mean(path, (30, 10, 20, 5))
    with pytest.raises(ValueError, match="no pixels"):
        raw_window_mean(path, (1, 1, 0, 5))
    junk = tmp_path / "junk.dng"
    junk.write_bytes(b"not a raw file at all" * 10)
    with pytest.raises(ValueError, match="junk.dng"):
        raw_window_mean(junk)


@pytest.mark.parametrize("cfa", ["RGGB", "BGGR", "GRBG"])
def test_simulated_camera_dng_window_mean(tmp_path, cfa):
    """DNGs written by the simulated camera's encoder (tifffile path, sim.encode.encode_dng)."""
    from sim.encode import encode_dng

    rng = np.random.default_rng(6)
    raw = np.clip(rng.normal(900, 40, (96, 128)), 0, 4095).astype(np.uint16)
    raw[0::2, 0::2] += 300  # a colour cast on one CFA position
    path = tmp_path / f"sim_{cfa}.dng"
    path.write_bytes(encode_dng(raw, black_level=64, white_level=4095, cfa_pattern=cfa))
    res = raw_window_mean(path, (17, 9, 64, 50))
    ref = raw_window_reference(path, (17, 9, 64, 50))
    for c, v in ref.items():
        assert res.channel_dn[c] == pytest.approx(v, rel=1e-12)
    # the cast lands on the channel named by the pattern's first letter (top-left position)
    top_left = cfa[0] if cfa[0] != "G" else "G"
    brightest = max(res.channel_dn, key=res.channel_dn.get)
    assert res.names[brightest] == top_left
