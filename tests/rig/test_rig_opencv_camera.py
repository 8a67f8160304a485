"""rig.opencv_camera through the real cv2.VideoCapture path, on image sequences (CAP_IMAGES)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rig.config import OpenCVCameraConfig
from rig.opencv_camera import OpenCVCamera
from rig.protocols import Camera, RigError


def _sequence(folder, frames: list[np.ndarray]) -> str:
    for i, img in enumerate(frames):
        assert cv2.imwrite(str(folder / f"f_{i:03d}.png"), img)
    return str(folder / "f_%03d.png")


def _cfg(device: str, **kw) -> OpenCVCameraConfig:
    return OpenCVCameraConfig(backend="opencv", device=device, **kw)


def _decode_png(payload: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)


def test_16bit_sequence_gives_lossless_linear16_frames(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 65536, size=(24, 32), dtype=np.uint16) for _ in range(3)]
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, frames), flush_frames=0, exposure_s=0.004))
    assert isinstance(cam, Camera)
    for expected in frames:
        frame = cam.capture()
        assert frame.suffix == ".png"
        assert frame.pixels.dtype == np.uint16 and np.array_equal(frame.pixels, expected)
        assert np.array_equal(_decode_png(frame.payload), expected)  # lossless payload
        assert frame.meta["pixel_format"] == "linear16"
        assert frame.meta["white_level"] == 65535 and frame.meta["black_level"] == 0
        assert frame.meta["exposure_s"] == 0.004
    cam.close()
    cam.close()


def test_8bit_colour_sequence_is_srgb8_in_rgb_order(tmp_path):
    rng = np.random.default_rng(1)
    bgr = [rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8) for _ in range(2)]
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, bgr), flush_frames=0, black_level=3, white_level=250))
    frame = cam.capture()
    assert frame.pixels.shape == (20, 30, 3) and frame.pixels.dtype == np.uint8
    assert np.array_equal(frame.pixels, bgr[0][:, :, ::-1])  # RGB in pixels
    assert np.array_equal(_decode_png(frame.payload), bgr[0])  # the PNG file has the right colours
    assert frame.meta["pixel_format"] == "srgb8"
    assert frame.meta["black_level"] == 3 and frame.meta["white_level"] == 250


def test_8bit_gray_sequence_is_mono_and_format_configurable(tmp_path):
    rng = np.random.default_rng(2)
    gray = [rng.integers(0, 256, size=(16, 16), dtype=np.uint8)]
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, gray), flush_frames=0, pixel_format="linear8"))
    frame = cam.capture()
    assert frame.pixels.ndim == 2 and np.array_equal(frame.pixels, gray[0])
    assert frame.meta["pixel_format"] == "linear8" and frame.meta["channels"] == 1


def test_flush_discards_flush_frames_frames(tmp_path):
    frames = [np.full((8, 8), 1000 * (i + 1), np.uint16) + np.eye(8, dtype=np.uint16) for i in range(6)]
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, frames), flush_frames=2))
    assert np.array_equal(cam.capture().pixels, frames[0])
    cam.flush()  # discards frames 1 and 2
    assert np.array_equal(cam.capture().pixels, frames[3])


def test_stale_frame_is_skipped_then_refused(tmp_path):
    a = np.arange(64, dtype=np.uint16).reshape(8, 8)
    b = a + 7
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, [a, a, b, b, b, b]), flush_frames=0, stale_retries=1))
    assert np.array_equal(cam.capture().pixels, a)
    assert np.array_equal(cam.capture().pixels, b)  # the repeated `a` was a stale buffer: re-read
    assert cam.stale_rejected == 1
    with pytest.raises(RigError) as info:  # b, b: still stale after 1 retry
        cam.capture()
    assert info.value.kind == "stale-frame" and info.value.transient


def test_constant_frames_are_not_called_stale(tmp_path):
    dark = np.zeros((8, 8), np.uint16)
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, [dark, dark]), flush_frames=0, stale_retries=0))
    cam.capture()
    assert cam.capture().pixels.max() == 0  # a dark frame twice is not a stale buffer


def test_exhausted_sequence_is_a_clean_rig_error(tmp_path):
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, [np.eye(4, dtype=np.uint8) * 9]), flush_frames=0))
    cam.capture()
    with pytest.raises(RigError) as info:
        cam.capture()
    assert info.value.kind == "dropped-frame"


def test_missing_device_is_a_rig_error(tmp_path):
    with pytest.raises(RigError) as info:
        OpenCVCamera(_cfg(str(tmp_path / "none_%03d.png")))
    assert info.value.kind == "camera-open"


def test_configure_records_and_validates(tmp_path):
    cam = OpenCVCamera(_cfg(_sequence(tmp_path, [np.eye(4, dtype=np.uint16) * 300]), flush_frames=0))
    cam.configure(0.03, 1.5)
    frame = cam.capture()
    assert frame.meta["exposure_s"] == 0.03 and frame.meta["gain"] == 1.5
    with pytest.raises(ValueError, match="exposure_s"):
        cam.configure(-1.0, 1.0)
    with pytest.raises(ValueError, match="gain"):
        cam.configure(0.01, float("nan"))
    cam.close()
    with pytest.raises(RigError):
        cam.capture()


@pytest.mark.parametrize("device", ["frames/f_%03d.kdc", "shot.CR2", "seq_%02d.rw2", "img_%03d.x3f"])
def test_raw_formats_are_refused_instead_of_read_as_their_thumbnail(device):
    with pytest.raises(RigError, match="RAW format.*raw-folder") as info:
        OpenCVCamera(_cfg(device))
    assert info.value.kind == "camera-open"


def test_real_kdc_sequence_is_refused_not_read_as_its_96x64_thumbnail(tmp_path):
    from pathlib import Path

    kdc = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "raw" / "RAW_KODAK_DC50.KDC"
    if not kdc.is_file():
        pytest.skip(f"real RAW file not found: {kdc}")
    (tmp_path / "f_000.kdc").write_bytes(kdc.read_bytes())
    with pytest.raises(RigError, match="embedded thumbnail"):
        OpenCVCamera(_cfg(str(tmp_path / "f_%03d.kdc")))


@pytest.mark.parametrize("device", ["/dev/video-goniorig-absent", "none_%03d.png", "97"])
def test_a_camera_that_cannot_be_opened_prints_no_opencv_warning(tmp_path, capfd, device):
    if device.startswith("none"):
        device = str(tmp_path / device)
    with pytest.raises(RigError) as info:
        OpenCVCamera(_cfg(device))
    assert info.value.kind == "camera-open"
    out, err = capfd.readouterr()
    assert "WARN" not in err and err == ""


class _Device:
    """Stands in for a V4L2 device (none on this machine): records every property set."""

    def __init__(self) -> None:
        self.props: dict[int, float] = {}

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def release(self) -> None:
        pass


@pytest.mark.parametrize("exposure_s", [0.001, 5.0, 30.0])
def test_the_read_timeout_follows_the_exposure(tmp_path, exposure_s):
    from rig.opencv_camera import READ_TIMEOUT_S, grab_timeout_s

    cam = OpenCVCamera(_cfg(_sequence(tmp_path, [np.eye(4, dtype=np.uint16) * 300]), flush_frames=0))
    cam.is_sequence, cam._cap = False, _Device()  # the device path of configure()
    cam.configure(exposure_s, 0.0)
    timeout_s = cam._cap.props[cv2.CAP_PROP_READ_TIMEOUT_MSEC] / 1000.0
    assert timeout_s == pytest.approx(grab_timeout_s(exposure_s))
    assert timeout_s >= READ_TIMEOUT_S and timeout_s > 2 * exposure_s  # a 5 s exposure cannot time out
    assert cam._cap.props[cv2.CAP_PROP_EXPOSURE] == round(exposure_s / 100e-6)
