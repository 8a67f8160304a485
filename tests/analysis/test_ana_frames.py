"""Frame decoding and linearisation: PNG16, sRGB PNG8, DNG via rawpy (CFA, no demosaic),
exposure/gain division, dark subtraction, frame averaging."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from analysis.frames import (
    FrameRecord,
    average_frames,
    dark_rate_image,
    linearise_pixels,
    load_frame,
    response_lut,
    srgb_to_linear,
)


def _rec(path: Path, meta: dict, exposure: float = 0.01, gain: float = 1.0) -> FrameRecord:
    return FrameRecord(path=path, angle_deg=0.0, exposure_s=exposure, gain=gain, meta=meta)


def test_srgb_curve_endpoints_and_continuity():
    v = np.linspace(0, 1, 10001)
    lin = srgb_to_linear(v)
    assert lin[0] == 0.0 and abs(lin[-1] - 1.0) < 1e-12
    assert np.all(np.diff(lin) > 0)
    # the two branches meet at 0.04045 (IEC 61966-2-1)
    assert abs(0.04045 / 12.92 - ((0.04045 + 0.055) / 1.055) ** 2.4) < 1e-6


def test_png16_linear_levels(tmp_path, synth):

    sig = np.full((20, 30), 0.25)
    meta = synth.write_png16(tmp_path / "a.png", sig, black=64, white=4095)
    f = load_frame(_rec(tmp_path / "a.png", meta, exposure=0.02, gain=2.0))
    assert f.signal.dtype == np.float32
    # quantisation of 12-bit codes: 1/4031 full scale
    assert np.allclose(f.signal, 0.25, atol=1.0 / 4031)
    assert np.allclose(f.radiance, 0.25 / (0.02 * 2.0), rtol=1e-3)
    assert not f.saturated.any() and not f.black.any()


def test_clip_masks_linear16():
    pixels = np.array([[0, 64, 2000, 4095]], dtype=np.uint16)
    sig, sat, blk = linearise_pixels(
        pixels, {"pixel_format": "linear16", "black_level": 64, "white_level": 4095}
    )
    assert sat.tolist() == [[False, False, False, True]]
    assert blk.tolist() == [[True, False, False, False]]
    assert sig[0, 1] == 0.0 and abs(sig[0, 3] - 1.0) < 1e-6


def test_srgb8_frame_is_linearised(tmp_path, synth):

    sig = np.full((10, 10), 0.18)
    meta = synth.write_srgb8(tmp_path / "g.png", sig)
    f = load_frame(_rec(tmp_path / "g.png", meta), response="srgb")
    assert abs(float(f.signal.mean()) - 0.18) < 0.005  # one 8-bit code near 0.18 is ~0.4 %
    raw = load_frame(_rec(tmp_path / "g.png", meta), response="linear")
    assert float(raw.signal.mean()) > 0.4  # without linearisation mid-grey reads ~0.46


def test_colour_frames_average_channels():
    px = np.zeros((2, 2, 3), dtype=np.uint8)
    px[..., 0], px[..., 1], px[..., 2] = 255, 0, 0
    sig, sat, blk = linearise_pixels(px, {"pixel_format": "srgb8"}, response="linear")
    assert np.allclose(sig, 1.0 / 3.0)
    assert sat.all() and not blk.any()


def test_response_lut_validation():
    with pytest.raises(ValueError, match="256"):
        response_lut("lut", lut=[0.0, 1.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        response_lut("lut", lut=list(np.linspace(1, 0, 256)))
    assert np.allclose(response_lut("gamma", gamma=2.0)[255], 1.0)


def test_dng_read_as_cfa_without_demosaic(tmp_path, synth):

    rng = np.random.default_rng(0)
    sig = 0.3 + 0.05 * rng.standard_normal((32, 48))
    meta = synth.write_dng(tmp_path / "r.dng", sig, black=256, white=16383)
    f = load_frame(_rec(tmp_path / "r.dng", meta))
    assert f.signal.shape == (32, 48)  # one value per photosite: no demosaicing
    assert f.cfa is not None and set(np.unique(f.cfa)) <= {0, 1, 2, 3}
    assert np.allclose(f.signal, np.clip(sig, 0, 1), atol=1.0 / (16383 - 256))


def test_bad_files_raise_with_name(tmp_path):
    p = tmp_path / "junk.png"
    p.write_bytes(b"not an image")
    with pytest.raises(ValueError, match="junk.png"):
        load_frame(_rec(p, {"pixel_format": "linear16"}))
    with pytest.raises(OSError, match="missing"):
        load_frame(_rec(tmp_path / "nothere.png", {}))
    with pytest.raises(ValueError, match="pixel_format"):
        linearise_pixels(np.zeros((2, 2), np.uint16), {"pixel_format": "yuv"})


def test_average_and_dark_subtraction(tmp_path, synth):

    rng = np.random.default_rng(3)
    recs = []
    for i in range(4):
        meta = synth.write_png16(tmp_path / f"l{i}.png", 0.40 + 0.01 * rng.standard_normal((16, 16)))
        recs.append(_rec(tmp_path / f"l{i}.png", meta, exposure=0.01))
    dmeta = synth.write_png16(tmp_path / "d.png", np.full((16, 16), 0.05))
    dark = dark_rate_image([load_frame(_rec(tmp_path / "d.png", dmeta, exposure=0.01))])
    avg = average_frames([load_frame(r) for r in recs], dark)
    assert len(avg.frames) == 4
    assert abs(float(avg.radiance.mean()) * 0.01 - 0.35) < 0.002
    with pytest.raises(ValueError, match="shape"):
        average_frames([load_frame(recs[0])], np.zeros((3, 3), np.float32))


def test_record_from_mapping_resolves_relative_paths(tmp_path):
    r = FrameRecord.from_mapping(
        {
            "file": "frames/a.png",
            "angle_deg": 5,
            "measured_deg": 5.01,
            "exposure_s": 0.02,
            "gain": 2,
            "t_start": 1.0,
            "t_end": 1.5,
        },
        tmp_path,
    )
    assert r.path == tmp_path / "frames" / "a.png"
    assert r.angle == pytest.approx(5.01) and r.t_mid == pytest.approx(1.25)
    with pytest.raises(ValueError, match="path"):
        FrameRecord.from_mapping({"angle_deg": 0})


def test_a_bad_frame_is_a_frame_error_naming_the_file_and_the_angle(tmp_path):
    from analysis.frames import FrameError, load_frame_checked

    p = tmp_path / "007_00_light_35.00deg.png"
    p.write_bytes(b"not an image")
    rec = FrameRecord(path=p, angle_deg=35.0, step=7, meta={"pixel_format": "linear16"})
    expected = r"^007_00_light_35.00deg.png \(light, 35 deg\): not a decodable"
    with pytest.raises(FrameError, match=expected) as e:
        load_frame_checked(rec)
    assert e.value.record is rec and "\n" not in str(e.value)
    with pytest.raises(FrameError, match=r"nothere.png \(light, 0 deg\): .*missing"):
        load_frame_checked(_rec(tmp_path / "nothere.png", {}))


def test_a_shape_mismatch_names_the_file_and_the_angle(tmp_path):
    import cv2

    from analysis.frames import FrameError, load_frame_checked

    p = tmp_path / "003_00_light_15.00deg.png"
    cv2.imwrite(str(p), np.full((24, 32), 1000, np.uint16))
    rec = FrameRecord(path=p, angle_deg=15.0, step=3, meta={"pixel_format": "linear16"})
    assert load_frame_checked(rec, shape=(24, 32)).signal.shape == (24, 32)
    expected = r"003_00_light_15.00deg.png \(light, 15 deg\): shape \(24, 32\) differs"
    with pytest.raises(FrameError, match=expected):
        load_frame_checked(rec, shape=(48, 64))


def test_every_libraw_suffix_is_read_as_raw_not_through_opencv(tmp_path):
    """A Kodak .KDC read through OpenCV gives its 96x64 thumbnail; load_frame reads the mosaic."""
    kdc = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "raw" / "RAW_KODAK_DC50.KDC"
    if not kdc.is_file():
        pytest.skip(f"real RAW file not found: {kdc}")
    p = tmp_path / "000_00_light_0.00deg.KDC"
    p.write_bytes(kdc.read_bytes())
    frame = load_frame(FrameRecord(path=p, angle_deg=0.0, meta={}))  # no pixel_format: by suffix
    assert frame.signal.shape == (512, 768) and frame.cfa is not None


def _dng_per_position_black(path: Path, raw: np.ndarray, black=(60, 62, 64, 66), white: int = 4095) -> Path:
    import io

    import tifffile

    bio = io.BytesIO()
    tags = [(33421, "H", 2, (2, 2)), (33422, "B", 4, (0, 1, 1, 2)), (50706, "B", 4, (1, 4, 0, 0)),
            (50707, "B", 4, (1, 2, 0, 0)), (50708, "s", 0, "goniorig test"), (50713, "H", 2, (2, 2)),
            (50714, "H", 4, tuple(black)), (50717, "H", 1, white),
            (50721, "2i", 9, (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1)), (50778, "H", 1, 21),
            (50728, "2I", 3, (1, 1, 1, 1, 1, 1))]
    tifffile.imwrite(bio, raw, photometric=32803, extratags=tags, subfiletype=0)
    path.write_bytes(bio.getvalue())
    return path


@pytest.mark.parametrize("box", [(0, 0, 64, 48), (7, 3, 40, 30), (13, 10, 14, 11), (50, 40, 99, 99)])
def test_window_only_raw_read_equals_the_full_decode_cut(tmp_path, box):
    """read_raw_box: the same values as read_raw_cfa cut to the box, at every CFA phase offset."""
    from analysis.frames import load_frame_checked, read_raw_box, read_raw_cfa

    rng = np.random.default_rng(9)
    raw = (66 + rng.integers(0, 3000, size=(48, 64))).astype(np.uint16)
    raw[0, 0] = 4095  # one saturated pixel
    path = _dng_per_position_black(tmp_path / "f.dng", raw)
    signal, sat, blk, _, _ = read_raw_cfa(path)
    part = read_raw_box(path, box)
    x0, y0 = box[0], box[1]
    x1, y1 = min(box[2], 64), min(box[3], 48)
    assert part.origin == (x0, y0) and part.full_shape == (48, 64)
    assert np.array_equal(part.signal, signal[y0:y1, x0:x1])
    assert np.array_equal(part.saturated, sat[y0:y1, x0:x1]) and np.array_equal(part.black, blk[y0:y1, x0:x1])
    rec = FrameRecord(path=path, angle_deg=10.0, exposure_s=0.02, meta={"pixel_format": "raw"})
    checked = load_frame_checked(rec, box=box, shape=(48, 64))
    assert np.array_equal(checked.radiance, signal[y0:y1, x0:x1] / np.float32(0.02))


def test_window_only_read_still_validates_the_whole_mosaic(tmp_path):
    from analysis.frames import InvalidRawError, read_raw_box

    rng = np.random.default_rng(10)
    raw = (66 + rng.integers(0, 3000, size=(48, 64))).astype(np.uint16)
    raw[32:48, 48:64] = 0  # a zero block outside the box
    with pytest.raises(InvalidRawError, match="all-zero 16x16 block at column 48, row 32"):
        read_raw_box(_dng_per_position_black(tmp_path / "f.dng", raw), (0, 0, 16, 16))


@pytest.mark.parametrize("fmt", ["dng", "png16"])
def test_fixed_window_analysis_reads_only_the_box_and_gives_the_full_frame_numbers(tmp_path, synth, fmt):
    """measure_visits in fixed mode (box reads) against window_stats on the full decoded frames."""
    from analysis.config import AnalysisConfig
    from analysis.frames import average_frames
    from analysis.pipeline import measure_visits
    from analysis.window import add_texture_sampling, fixed_window, window_stats

    recs = [FrameRecord.from_mapping(r) for r in
            synth.make_session(tmp_path, lambda a: 0.5 * np.cos(np.radians(a)), np.arange(0.0, 61.0, 20.0),
                               frames_per_angle=2, fmt=fmt)]
    fixed = [21, 17, 60, 40]
    cfg = AnalysisConfig(window={"mode": "fixed", "fixed": fixed, "min_pixels": 40})
    visits, _ = measure_visits(recs, cfg, [])
    full_shape = load_frame(recs[0]).signal.shape
    refs, wins = [], []
    for v in visits:
        frames = [load_frame(r) for r in recs if r.step == v.step]
        avg = average_frames(frames)
        wins.append(fixed_window(avg.radiance.shape, fixed, v.measured_deg))
        refs.append(window_stats(avg.radiance, avg.frames, avg.saturated, avg.black, wins[-1], 40,
                                 cfg.saturation_fraction, cfg.black_fraction, cfg.window.subwindows))
    # the pipeline's texture-sampling step (eqs. W2-W3), applied to the full-frame statistics alike
    refs = add_texture_sampling(refs, [v.measured_deg for v in visits], cfg.reference_angle_deg)
    for v, ref, win in zip(visits, refs, wins, strict=True):
        for f in dataclasses.fields(ref):  # identical numbers (arrays compared element by element)
            got, want = getattr(v.stats, f.name), getattr(ref, f.name)
            assert np.array_equal(got, want) if isinstance(want, np.ndarray) else got == want, f.name
        assert v.window.bbox == win.bbox  # full-frame coordinates
        assert v.thumb.shape[0] < full_shape[0]  # only the box was kept


def test_full_well_below_the_white_level_is_flagged_saturated():
    """A sensor clipping at its full well below the ADC range: codes at or above the camera's
    saturation_level are saturated (they bias a window mean low), lower codes are not."""
    import numpy as np

    from analysis.frames import linearise_pixels

    px = np.array([[4000, 4062], [4063, 4095]], dtype=np.uint16)
    meta = {"pixel_format": "linear16", "black_level": 64, "white_level": 4095, "saturation_level": 4063}
    _, sat, _ = linearise_pixels(px, meta)
    assert sat.tolist() == [[False, False], [True, True]]
    _, sat, _ = linearise_pixels(px, {k: v for k, v in meta.items() if k != "saturation_level"})
    assert sat.tolist() == [[False, False], [False, True]]
    codes = np.array([[250, 251], [252, 255]], dtype=np.uint8)
    _, sat, _ = linearise_pixels(codes, {"pixel_format": "srgb8", "saturation_level": 252})
    assert sat.tolist() == [[False, False], [True, True]]


def test_clip_masks_per_channel_rules_and_the_cameras_saturation_level() -> None:
    """Saturated where any channel reaches the clip code, black only where every channel is 0; the
    camera's saturation_level lowers the clip code, never raises it above the file's white level."""
    from analysis.frames import clip_masks, saturation_code

    px = np.array([[[250, 10, 10], [0, 0, 0], [0, 5, 0], [249, 249, 249]]], dtype=np.uint8)
    sat, blk = clip_masks(px, saturation_code({"saturation_level": 250}, 255.0))
    assert sat.tolist() == [[True, False, False, False]]
    assert blk.tolist() == [[False, True, False, False]]
    assert saturation_code({}, 255.0) == 255.0
    assert saturation_code({"saturation_level": 4000}, 1023.0) == 1023.0
    grey_sat, grey_blk = clip_masks(px[:, :, 0], 255.0)
    assert not grey_sat.any() and grey_blk.tolist() == [[False, True, True, False]]
