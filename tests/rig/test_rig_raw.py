"""rig.raw_decode and rig.raw_folder on Bayer DNGs written here with tifffile (CFA + DNG tags)."""

from __future__ import annotations

import io
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rig.clock import WallClock
from rig.config import RawFolderCameraConfig
from rig.protocols import Camera, RigError
from rig.raw_decode import InvalidRawError, decode_raw, decode_raw_file
from rig.raw_folder import RawFolderCamera

CFA_CODES = {"RGGB": (0, 1, 1, 2), "BGGR": (2, 1, 1, 0), "GRBG": (1, 0, 2, 1), "GBRG": (1, 2, 0, 1)}


def write_dng(raw: np.ndarray, black=(60, 62, 64, 66), white: int = 4095, pattern: str = "RGGB") -> bytes:
    """A minimal Bayer DNG (uncompressed, one IFD) that LibRaw reads back pixel-exact."""
    import tifffile

    bio = io.BytesIO()
    extratags = [
        (33421, "H", 2, (2, 2)),  # CFARepeatPatternDim
        (33422, "B", 4, CFA_CODES[pattern]),  # CFAPattern
        (50706, "B", 4, (1, 4, 0, 0)),  # DNGVersion
        (50707, "B", 4, (1, 2, 0, 0)),  # DNGBackwardVersion
        (50708, "s", 0, "goniorig test"),  # UniqueCameraModel
        (50713, "H", 2, (2, 2)),  # BlackLevelRepeatDim
        (50714, "H", 4, tuple(black)),  # BlackLevel, row-major over the 2x2 tile
        (50717, "H", 1, white),  # WhiteLevel
        (50721, "2i", 9, (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1)),  # ColorMatrix1
        (50778, "H", 1, 21),  # CalibrationIlluminant1 D65
        (50728, "2I", 3, (1, 1, 1, 1, 1, 1)),  # AsShotNeutral
    ]
    tifffile.imwrite(bio, raw, photometric=32803, extratags=extratags, subfiletype=0)
    return bio.getvalue()


def mosaic(h: int = 48, w: int = 64, seed: int = 0, black: int = 66) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (black + rng.integers(0, 3000, size=(h, w))).astype(np.uint16)


# ---------------------------------------------------------------------------- raw_decode


@pytest.mark.parametrize("pattern", sorted(CFA_CODES))
def test_decode_is_pixel_exact_with_levels_and_layout(pattern):
    raw = mosaic(seed=3)
    black = (60, 62, 64, 66)
    image = decode_raw(write_dng(raw, black=black, white=4000, pattern=pattern), "x.dng")
    assert image.cfa.dtype == np.uint16 and np.array_equal(image.cfa, raw)
    assert image.cfa_pattern == pattern
    assert image.white_level == 4000
    # the black level at each position of the 2x2 tile is the tag's value at that position
    tile = image.black_map()[:2, :2].ravel().tolist()
    assert tile == [float(b) for b in black]
    assert image.colors.shape == raw.shape
    assert np.array_equal(image.colors[:2, :2], image.raw_pattern)


def test_linear_is_black_subtracted_over_range():
    raw = mosaic(seed=4)
    image = decode_raw(write_dng(raw, black=(50, 60, 70, 80), white=4095))
    lin = image.linear()
    black = np.tile(np.array([[50.0, 60.0], [70.0, 80.0]]), (raw.shape[0] // 2, raw.shape[1] // 2))
    assert np.allclose(lin, (raw - black) / (4095 - black))


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.6, 0.9, 0.999])
def test_truncated_dng_is_refused(fraction):
    data = write_dng(mosaic())
    with pytest.raises(InvalidRawError, match="cut.dng"):
        decode_raw(data[: int(len(data) * fraction)], "cut.dng")


def test_zero_filled_file_is_refused():
    n = len(write_dng(mosaic()))
    with pytest.raises(InvalidRawError, match="zero-filled"):
        decode_raw(bytes(n), "z.dng")


def test_zero_filled_tail_of_pixel_data_is_refused():
    data = bytearray(write_dng(mosaic(h=64, w=64)))
    data[-64 * 2 * 10 :] = bytes(64 * 2 * 10)  # the last 10 rows of uint16 pixels zeroed, size unchanged
    with pytest.raises(InvalidRawError, match="rows are all zero"):
        decode_raw(bytes(data), "tail.dng")


def test_constant_mosaic_is_refused():
    with pytest.raises(InvalidRawError, match="constant"):
        decode_raw(write_dng(np.full((32, 32), 64, np.uint16)), "flat.dng")


def test_not_a_raw_file_is_refused(tmp_path):
    p = tmp_path / "notes.dng"
    p.write_bytes(b"this is not a raw file at all" * 10)
    with pytest.raises(InvalidRawError, match="notes.dng"):
        decode_raw_file(p)


def test_dark_frame_with_zero_rows_only_in_noise_is_accepted():
    # a legitimately dark mosaic near black with a zero *first* row must not be mistaken for truncation
    raw = mosaic(black=64)
    raw[0] = 0
    image = decode_raw(write_dng(raw), "dark.dng")
    assert np.array_equal(image.cfa, raw)


# ---------------------------------------------------------------------------- raw_folder


def _camera(folder: Path, **kw) -> RawFolderCamera:
    cfg = RawFolderCameraConfig(
        backend="raw-folder",
        folder=str(folder),
        timeout_s=kw.pop("timeout_s", 3.0),
        settle_s=kw.pop("settle_s", 0.05),
        poll_s=0.01,
        **kw,
    )
    return RawFolderCamera(cfg, WallClock())


def _trigger_writing(src: Path, folder: Path) -> str:
    """A trigger command: a Python one-liner copying src into folder under a new numbered name."""
    code = (
        "import sys,shutil,pathlib;f=pathlib.Path(sys.argv[2]);"
        "n=len(list(f.glob('*.dng')));shutil.copy(sys.argv[1], f/('IMG_%04d.dng'%n))"
    )
    import shlex

    return shlex.join([sys.executable, "-c", code, str(src), str(folder)])


def test_raw_folder_triggers_and_returns_the_new_file(tmp_path):
    folder = tmp_path / "card"
    folder.mkdir()
    raw = mosaic(seed=7)
    src = tmp_path / "shot.dng"
    src.write_bytes(write_dng(raw, pattern="BGGR"))
    (folder / "OLD_0000.dng").write_bytes(write_dng(mosaic(seed=1)))  # present before: never the frame
    cam = _camera(folder, trigger_command=_trigger_writing(src, folder), exposure_s=0.02, gain=2.0)
    assert isinstance(cam, Camera)
    frame = cam.capture()
    assert frame.payload == src.read_bytes()
    assert frame.suffix == ".dng"
    assert np.array_equal(frame.pixels, raw)
    assert frame.meta["pixel_format"] == "raw"
    assert frame.meta["cfa_pattern"] == "BGGR"
    assert frame.meta["white_level"] == 4095
    assert sorted(frame.meta["black_level"]) == [60.0, 62.0, 64.0, 66.0]
    assert frame.meta["exposure_s"] == 0.02 and frame.meta["gain"] == 2.0
    assert cam.last_file is not None and cam.last_file.name == "IMG_0001.dng"
    second = cam.capture()  # a second trigger gives the next file, not the first one again
    assert second.meta["source_file"] == "IMG_0002.dng"
    cam.close()
    cam.close()


def test_raw_folder_times_out_without_a_new_file(tmp_path):
    (tmp_path / "a.dng").write_bytes(write_dng(mosaic()))
    cam = _camera(tmp_path, timeout_s=0.2)
    with pytest.raises(RigError) as info:
        cam.capture()
    assert info.value.kind == "dropped-frame" and info.value.transient


def test_raw_folder_waits_for_a_file_being_written(tmp_path):
    data = write_dng(mosaic(h=128, w=128, seed=9))
    cam = _camera(tmp_path, settle_s=0.4, timeout_s=10.0)

    def slow_writer():
        with open(tmp_path / "IMG_0001.dng", "wb") as fh:
            for i in range(0, len(data), 4096):
                fh.write(data[i : i + 4096])
                fh.flush()
                time.sleep(0.01)

    t = threading.Thread(target=slow_writer)
    t.start()
    try:
        frame = cam.capture()
    finally:
        t.join()
    assert frame.payload == data  # never the partial file


def test_raw_folder_refuses_a_truncated_file_as_transient_invalid_frame(tmp_path):
    data = write_dng(mosaic())
    cam = _camera(tmp_path, timeout_s=2.0)
    threading.Timer(0.05, lambda: (tmp_path / "IMG_0001.dng").write_bytes(data[: len(data) // 2])).start()
    with pytest.raises(RigError) as info:
        cam.capture()
    assert info.value.kind == "invalid-frame" and info.value.transient
    # the re-capture takes the next, complete file
    threading.Timer(0.05, lambda: (tmp_path / "IMG_0002.dng").write_bytes(data)).start()
    assert cam.capture().payload == data


def test_raw_folder_refuses_a_zero_filled_file(tmp_path):
    n = len(write_dng(mosaic()))
    cam = _camera(tmp_path, timeout_s=2.0)
    threading.Timer(0.05, lambda: (tmp_path / "IMG_0001.dng").write_bytes(bytes(n))).start()
    with pytest.raises(RigError) as info:
        cam.capture()
    assert info.value.kind == "invalid-frame"


def test_raw_folder_failing_trigger_is_a_rig_error(tmp_path):
    import shlex

    cmd = shlex.join([sys.executable, "-c", "import sys; sys.exit('shutter jammed')"])
    cam = _camera(tmp_path, trigger_command=cmd)
    with pytest.raises(RigError, match="shutter jammed") as info:
        cam.capture()
    assert info.value.kind == "trigger-failed"


def test_raw_folder_never_takes_a_file_from_before_flush_and_capture(tmp_path):
    cam = _camera(tmp_path, timeout_s=0.2)
    (tmp_path / "late.dng").write_bytes(write_dng(mosaic()))  # arrives after construction, before flush
    cam.flush()
    with pytest.raises(RigError):
        cam.capture()


def test_raw_folder_missing_folder(tmp_path):
    with pytest.raises(RigError, match="does not exist"):
        _camera(tmp_path / "nope")


@pytest.mark.parametrize("pattern", ["RGGB", "GBRG"])
def test_raw_folder_reads_the_simulator_dngs(tmp_path, pattern):
    from sim.encode import encode_dng

    raw = mosaic(h=40, w=56, seed=11, black=128)
    data = encode_dng(raw, black_level=128, white_level=16383, cfa_pattern=pattern)
    image = decode_raw(data, "sim.dng")
    assert np.array_equal(image.cfa, raw) and image.cfa_pattern == pattern
    assert image.black_level == (128.0,) * 4 and image.white_level == 16383
    cam = _camera(tmp_path, timeout_s=2.0)
    threading.Timer(0.05, lambda: (tmp_path / "SIM_0001.dng").write_bytes(data)).start()
    frame = cam.capture()
    assert frame.payload == data and frame.meta["cfa_pattern"] == pattern
    with pytest.raises(InvalidRawError):
        decode_raw(data[: len(data) - 1000], "sim-cut.dng")


def test_importing_the_drivers_imports_no_hardware_library():
    import subprocess

    code = (
        "import sys, rig.dynamixel, rig.opencv_camera, rig.raw_folder, rig.raw_decode;"
        "bad = [m for m in ('dynamixel_sdk', 'cv2', 'rawpy', 'serial') if m in sys.modules];"
        "print(','.join(bad)); sys.exit(1 if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr


def test_exif_exposure_and_iso_are_recorded(tmp_path):
    import tifffile

    raw = mosaic(seed=12)
    bio = io.BytesIO()
    tags = [
        (33421, "H", 2, (2, 2)),
        (33422, "B", 4, CFA_CODES["RGGB"]),
        (50706, "B", 4, (1, 4, 0, 0)),
        (50714, "H", 1, 64),
        (50717, "H", 1, 4095),
        (33434, "2I", 1, (1, 250)),  # ExposureTime 1/250 s
        (34855, "H", 1, 400),  # ISO 400
    ]
    tifffile.imwrite(bio, raw, photometric=32803, extratags=tags, subfiletype=0)
    data = bio.getvalue()
    cam = _camera(tmp_path, timeout_s=2.0, exposure_s=0.5)
    threading.Timer(0.05, lambda: (tmp_path / "IMG_0001.dng").write_bytes(data)).start()
    frame = cam.capture()
    assert frame.meta["exposure_s"] == pytest.approx(0.004) and frame.meta["exposure_source"] == "exif"
    assert frame.meta["iso"] == 400.0
    # a file without EXIF exposure keeps the configured value
    threading.Timer(0.05, lambda: (tmp_path / "IMG_0002.dng").write_bytes(write_dng(raw))).start()
    frame = cam.capture()
    assert frame.meta["exposure_s"] == 0.5 and frame.meta["exposure_source"] == "config"


# ---------------------------------------------------------------------------- exposure-long timeouts

class _ExposingCamera:
    """A simulated clock on which a tethered camera writes its file `exposure_s` after the trigger."""

    def __init__(self, folder: Path, exposure_s: float, payload: bytes) -> None:
        self.t, self.folder, self.due, self.payload = 0.0, folder, exposure_s + 0.3, payload
        self.written = False

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)
        if not self.written and self.t >= self.due:
            (self.folder / "IMG_0001.dng").write_bytes(self.payload)
            self.written = True


def test_raw_folder_wait_follows_a_5_s_exposure(tmp_path):
    """timeout_s = 2 s; the camera writes its file 5.3 s after the trigger (a 5 s exposure)."""
    raw = mosaic(seed=21)
    clock = _ExposingCamera(tmp_path, 5.0, write_dng(raw))
    cfg = RawFolderCameraConfig(backend="raw-folder", folder=str(tmp_path), timeout_s=2.0, settle_s=0.1,
                                poll_s=0.05)
    cam = RawFolderCamera(cfg, clock)
    cam.configure(5.0, 1.0)
    frame = cam.capture()
    assert np.array_equal(frame.pixels, raw) and 5.3 <= clock.t <= 7.0
    # and the wait still ends: nothing arrives within exposure + timeout_s
    clock2 = _ExposingCamera(tmp_path / "none", 5.0, b"")
    (tmp_path / "none").mkdir()
    clock2.written = True
    cam2 = RawFolderCamera(RawFolderCameraConfig(backend="raw-folder", folder=str(tmp_path / "none"),
                                                 timeout_s=2.0, poll_s=0.05), clock2)
    cam2.configure(5.0, 1.0)
    with pytest.raises(RigError, match=r"within 7 s \(exposure 5 s \+ camera.timeout_s 2 s\)"):
        cam2.capture()
    assert 7.0 <= clock2.t <= 7.1


def test_raw_folder_trigger_timeout_follows_the_exposure(tmp_path):
    """A trigger command that blocks for its 1.2 s exposure (gphoto2 --capture-image-and-download
    does) with trigger_timeout_s = 0.5 s is not killed."""
    raw = mosaic(seed=22)
    src = tmp_path / "src.dng"
    src.write_bytes(write_dng(raw))
    folder = tmp_path / "cam"
    folder.mkdir()
    code = "import sys,time,shutil;time.sleep(1.2);shutil.copy(sys.argv[1], sys.argv[2] + '/IMG_1.dng')"
    import shlex

    cam = _camera(folder, trigger_command=shlex.join([sys.executable, "-c", code, str(src), str(folder)]),
                  trigger_timeout_s=0.5)
    cam.configure(1.2, 1.0)
    assert np.array_equal(cam.capture().pixels, raw)


def test_raw_folder_takes_every_libraw_format_and_reads_its_mosaic_not_the_thumbnail(tmp_path):
    kdc = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "raw" / "RAW_KODAK_DC50.KDC"
    if not kdc.is_file():
        pytest.skip(f"real RAW file not found: {kdc}")
    folder = tmp_path / "cam"
    folder.mkdir()
    cam = _camera(folder, pattern="*.KDC", timeout_s=2.0)
    threading.Timer(0.05, lambda: (folder / "DC50_0001.KDC").write_bytes(kdc.read_bytes())).start()
    frame = cam.capture()
    assert frame.pixels.shape == (512, 768)  # OpenCV would return the 96x64 thumbnail
    assert frame.suffix == ".kdc" and frame.meta["pixel_format"] == "raw"
    assert frame.meta["white_level"] == 16383
