"""The one RAW validation (analysis.raw_validate) as every decode path applies it: capture
(rig.raw_decode.decode_raw) and analysis (analysis.frames.read_raw_cfa, analysis.raw_window) give the
same verdict, on synthetic damage and on the real files in ../shared/data/raw/."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from analysis.frames import read_raw_cfa
from analysis.raw_validate import MOSTLY_BLACK, RAW_SUFFIXES, InvalidRawError, validate_mosaic
from analysis.raw_window import raw_window_mean
from rig.raw_decode import decode_raw
from sim.encode import encode_dng

RAW_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "raw"
STUBS = sorted(p.name for p in RAW_DIR.glob("exiftool_*")) if RAW_DIR.is_dir() else []


DECODERS = {  # every RAW decode of the project
    "capture": lambda p: decode_raw(p.read_bytes(), p.name),
    "read_raw_cfa": read_raw_cfa,
    "raw_window_mean": raw_window_mean,
}


def scene(h: int = 64, w: int = 96, black: int = 64, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (black + 200 + rng.normal(0, 20, (h, w))).clip(0, 4095).round().astype(np.uint16)


def write(tmp_path: Path, raw: np.ndarray, name: str = "f.dng", black: int = 64, white: int = 4095) -> Path:
    path = tmp_path / name
    path.write_bytes(encode_dng(raw, black_level=black, white_level=white, cfa_pattern="RGGB"))
    return path


# ------------------------------------------------------------------ the rules, on bare mosaics

def test_good_mosaic_and_noisy_dark_frame_pass():
    validate_mosaic(scene(), np.full((2, 2), 64.0), 4095, "ok")
    rng = np.random.default_rng(1)
    dark = (64 + rng.normal(0, 1.0, (64, 96))).round().astype(np.uint16)  # P(v <= black) ~ 0.69
    validate_mosaic(dark, 64.0, 4095, "dark")


def test_one_value_above_white_is_refused_with_its_place():
    raw = scene()
    raw[37, 51] = 4096
    where = r"x: value 4096 above the white level 4095 \(row 37, column 51\)"
    with pytest.raises(InvalidRawError, match=where):
        validate_mosaic(raw, 64.0, 4095, "x")


def test_mostly_black_is_refused_and_the_limit_is_two_sided():
    raw = scene()
    flat = raw.reshape(-1)
    n_black = int(np.ceil(MOSTLY_BLACK * flat.size)) + 1  # just over the limit
    flat[:n_black] = 0
    with pytest.raises(InvalidRawError, match="at or below the black level"):
        validate_mosaic(raw, 64.0, 4095, "x")
    raw = scene()
    flat = raw.reshape(-1)
    flat[: int(MOSTLY_BLACK * flat.size) - 200] = 64  # just under it, and no zero block: accepted
    validate_mosaic(raw, 64.0, 4095, "x")


@pytest.mark.parametrize("where", [(0, 0), (32, 48), (48, 80)])
def test_a_zero_block_anywhere_is_refused(where):
    y, x = where
    raw = scene()
    raw[y : y + 16, x : x + 16] = 0  # aligned 16x16 hole
    with pytest.raises(InvalidRawError, match="all-zero 16x16 block"):
        validate_mosaic(raw, 64.0, 4095, "x")


@pytest.mark.parametrize("where", [(3, 5), (27, 61)])
def test_an_unaligned_32x32_zero_hole_is_found(where):
    y, x = where
    raw = scene()
    raw[y : y + 32, x : x + 32] = 0  # contains an aligned 16x16 tile wherever it lies
    with pytest.raises(InvalidRawError, match="all-zero 16x16 block"):
        validate_mosaic(raw, 64.0, 4095, "x")


def test_zero_rows_in_the_middle_and_at_the_bottom_are_refused_but_one_stray_row_is_not():
    raw = scene()
    raw[20:23] = 0
    with pytest.raises(InvalidRawError, match="rows 20-22 of 64 are all zero"):
        validate_mosaic(raw, 64.0, 4095, "x")
    raw = scene()
    raw[-5:] = 0
    with pytest.raises(InvalidRawError, match="last 5 of 64 rows are all zero"):
        validate_mosaic(raw, 64.0, 4095, "x")
    raw = scene()
    raw[0] = 0
    validate_mosaic(raw, 64.0, 4095, "x")


# ------------------------------------------------------------------ the same verdict on every path

@pytest.mark.parametrize("path_name", sorted(DECODERS))
@pytest.mark.parametrize(
    "damage, match",
    [
        ("above-white", "above the white level"),
        ("mostly-black", "at or below the black level"),
        ("zero-block", "all-zero 16x16 block"),
    ],
)
def test_every_decode_path_refuses_the_same_damage(tmp_path, path_name, damage, match):
    raw = scene()
    white = 4095
    if damage == "above-white":  # the file says white = 3000; one pixel holds 4000
        raw[10, 10], white = 4000, 3000
    elif damage == "mostly-black":
        raw[:60] = 0
    else:
        raw[32:48, 16:32] = 0
    path = write(tmp_path, raw, white=white)
    with pytest.raises(InvalidRawError, match=match):
        DECODERS[path_name](path)


@pytest.mark.parametrize("path_name", sorted(DECODERS))
def test_every_decode_path_accepts_a_good_file(tmp_path, path_name):
    DECODERS[path_name](write(tmp_path, scene()))


# ------------------------------------------------------------------ real files

def _need_raw_dir() -> None:
    if not RAW_DIR.is_dir():
        pytest.skip(f"real RAW files not found: {RAW_DIR}")


@pytest.mark.parametrize("path_name", sorted(DECODERS))
def test_real_kodak_dc50_kdc_is_accepted_as_its_full_mosaic(path_name):
    _need_raw_dir()
    path = RAW_DIR / "RAW_KODAK_DC50.KDC"
    out = DECODERS[path_name](path)
    if path_name == "capture":
        assert out.cfa.shape == (512, 768) and out.white_level == 16383
    elif path_name == "read_raw_cfa":
        assert out[0].shape == (512, 768) and np.isfinite(out[0]).all()
    else:
        assert out.window == (0, 0, 768, 512) and 0 < out.mean < 1


@pytest.mark.parametrize("path_name", sorted(DECODERS))
@pytest.mark.parametrize("stub", STUBS or ["<absent>"])
def test_real_stripped_stubs_are_refused_in_one_line_without_third_party_stderr(capfd, path_name, stub):
    _need_raw_dir()
    path = RAW_DIR / stub
    with pytest.raises(InvalidRawError) as info:  # never a LibRaw exception, never a result
        DECODERS[path_name](path)
    message = str(info.value)
    assert stub in message and "\n" not in message
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # LibRaw's "Unexpected end of file" etc. captured, not printed


def test_libraw_formats_of_the_real_files_are_raw_suffixes():
    _need_raw_dir()
    suffixes = {p.suffix.lower() for p in RAW_DIR.iterdir()} - {".tif"}
    assert suffixes <= RAW_SUFFIXES
    assert ".tif" not in RAW_SUFFIXES and ".png" not in RAW_SUFFIXES


def test_no_third_party_line_reaches_a_real_terminal_stderr():
    """In a fresh process (no pytest log capture): LibRaw's C-level lines and tifffile's log
    warnings ("RAW format 0x0055 not supported") stay out of stderr; our error is all there is."""
    import subprocess
    import sys

    _need_raw_dir()
    code = (
        "import sys, pathlib\n"
        "from rig.raw_decode import decode_raw\n"
        "from analysis.frames import read_raw_cfa\n"
        "from analysis.raw_window import raw_window_mean\n"
        "for p in sorted(pathlib.Path(sys.argv[1]).iterdir()):\n"
        "    for f in (lambda: decode_raw(p.read_bytes(), p.name), lambda: read_raw_cfa(p),\n"
        "              lambda: raw_window_mean(p)):\n"
        "        try:\n"
        "            f()\n"
        "        except ValueError as exc:\n"
        "            print(exc)\n"
    )
    done = subprocess.run([sys.executable, "-c", code, str(RAW_DIR)], capture_output=True, text=True,
                          timeout=120, cwd=Path(__file__).resolve().parents[2])
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert len(done.stdout.splitlines()) == 3 * (len(STUBS))  # every stub refused by all three paths
