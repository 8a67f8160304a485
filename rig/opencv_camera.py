"""A UVC/V4L2 camera, or an image sequence, through `cv2.VideoCapture` (imported lazily).

Devices (an index or a /dev/video path) open with the V4L2 backend on Linux and are put into
manual mode: CAP_PROP_AUTO_EXPOSURE 3 then 1 (some drivers only accept manual exposure after
leaving aperture priority), CAP_PROP_EXPOSURE in 100 us units, fixed gain, auto white balance off
and a fixed white-balance temperature. Every `set` return is checked: a refused exposure raises
RigError(kind="camera-setting"); a refused gain or white balance is logged as a warning and
recorded in `identity()["refused"]`. FOURCC "Y16 " with CAP_PROP_CONVERT_RGB = 0 gives uint16 frames.

A device string containing '%' ("frames/f_%03d.png") opens with cv2.CAP_IMAGES, so the same code
path reads files; camera properties cannot be set there, so exposure and gain are recorded as
configured.

Frames are stored as lossless PNG. `pixels` is HxW (mono) or HxWx3 in RGB order.

The frame-grab timeout follows the exposure: `configure` sets CAP_PROP_READ_TIMEOUT_MSEC to
`grab_timeout_s(exposure_s)` = READ_TIMEOUT_S + 2 x exposure (a frame in flight when the exposure
changes plus the new one), so a 5 s exposure never times out at OpenCV's 10 s default.

RAW files (every LibRaw suffix, `analysis.raw_validate.RAW_SUFFIXES`) are refused: OpenCV would
return their embedded thumbnail (96x64 for a Kodak KDC); the raw-folder backend reads the mosaic.
OpenCV's own log lines (WARN when a device cannot be opened) are silenced: the project reports
the error itself, in one line.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from analysis.raw_validate import is_raw_suffix
from rig.config import OpenCVCameraConfig
from rig.protocols import Frame, RigError

log = logging.getLogger(__name__)

EXPOSURE_UNIT_S = 100e-6  # V4L2 exposure_time_absolute unit
MAX_SIDE_PX = 20000
READ_TIMEOUT_S = 10.0  # OpenCV's V4L2 default select() timeout, kept as the floor


def grab_timeout_s(exposure_s: float) -> float:
    """Seconds to wait for one frame at `exposure_s` (s): READ_TIMEOUT_S + 2 x exposure."""
    return READ_TIMEOUT_S + 2.0 * float(exposure_s)


class OpenCVCamera:
    """Camera protocol over cv2.VideoCapture (device or image sequence)."""

    def __init__(self, cfg: OpenCVCameraConfig) -> None:
        import cv2

        # a device that will not open is reported by us, in one line (RigError camera-open):
        # silence OpenCV's own "[ WARN:0@...] global cap_v4l.cpp ..." lines about it
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        self._cv2 = cv2
        self.cfg = cfg
        self._closed = False
        self._refused: list[str] = []
        self._exposure_s = cfg.exposure_s
        self._gain = cfg.gain
        self._last_digest: bytes | None = None
        self.frames_captured = 0
        self.stale_rejected = 0
        device = cfg.device
        self.is_sequence = isinstance(device, str) and "%" in device
        if isinstance(device, str) and is_raw_suffix(Path(device).suffix):
            self._closed = True
            raise RigError(
                f"camera: {device!r} is a RAW format ({Path(device).suffix}): OpenCV would return its "
                "embedded thumbnail; use camera.backend = \"raw-folder\"",
                kind="camera-open",
            )
        if self.is_sequence:
            self._cap = cv2.VideoCapture(device, cv2.CAP_IMAGES)
        elif isinstance(device, int) or (isinstance(device, str) and device.isdigit()):
            self._cap = cv2.VideoCapture(int(device), _device_api(cv2))
        else:
            self._cap = cv2.VideoCapture(device, _device_api(cv2))
        if not self._cap.isOpened():
            self._cap.release()
            self._closed = True
            raise RigError(f"camera: cannot open {device!r} with OpenCV", kind="camera-open")
        try:
            if not self.is_sequence:
                self._setup_device()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ device setup

    def _set(self, prop: int, value: float, name: str, required: bool) -> bool:
        ok = bool(self._cap.set(prop, value))
        if not ok:
            msg = f"camera {self.cfg.device!r} refused {name} = {value}"
            if required:
                raise RigError(msg, kind="camera-setting")
            if name not in self._refused:  # warn once per setting, not on every configure()
                log.warning("%s", msg)
                self._refused.append(name)
        return ok

    def _setup_device(self) -> None:
        cv2, cfg = self._cv2, self.cfg
        if cfg.fourcc:
            code = cv2.VideoWriter_fourcc(*cfg.fourcc.ljust(4)[:4])
            self._set(cv2.CAP_PROP_FOURCC, code, f"FOURCC {cfg.fourcc!r}", required=True)
            if cfg.fourcc.strip().upper() == "Y16":
                self._set(cv2.CAP_PROP_CONVERT_RGB, 0, "CONVERT_RGB", required=True)
        if cfg.width:
            self._set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width, "width", required=True)
        if cfg.height:
            self._set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height, "height", required=True)
        self._set(cv2.CAP_PROP_AUTO_EXPOSURE, 3, "auto exposure (aperture priority)", required=False)
        self._set(cv2.CAP_PROP_AUTO_EXPOSURE, 1, "manual exposure (AUTO_EXPOSURE = 1)", required=True)
        if cfg.wb_temperature_k is not None:
            self._set(cv2.CAP_PROP_AUTO_WB, 0, "auto white balance off", required=False)
            self._set(
                cv2.CAP_PROP_WB_TEMPERATURE, cfg.wb_temperature_k, "white balance temperature", required=False
            )
        self.configure(cfg.exposure_s, cfg.gain)

    # ------------------------------------------------------------------ Camera protocol

    def configure(self, exposure_s: float, gain: float) -> None:
        """Manual exposure (seconds, sent in 100 us units) and gain (driver units; 0 = lowest)."""
        if not (np.isfinite(exposure_s) and exposure_s > 0):
            raise ValueError(f"camera: exposure_s must be positive (got {exposure_s})")
        if not (np.isfinite(gain) and gain >= 0):
            raise ValueError(f"camera: gain must be non-negative (got {gain})")
        if not self.is_sequence:
            cv2 = self._cv2
            units = max(1.0, round(exposure_s / EXPOSURE_UNIT_S))
            self._set(
                cv2.CAP_PROP_EXPOSURE, units, f"exposure {exposure_s} s ({units:g} x 100 us)", required=True
            )
            back = self._cap.get(cv2.CAP_PROP_EXPOSURE)
            if back > 0 and abs(back - units) > max(1.0, 0.05 * units):
                log.warning("camera: exposure reads back as %g x 100 us instead of %g", back, units)
                exposure_s = back * EXPOSURE_UNIT_S
            else:
                exposure_s = units * EXPOSURE_UNIT_S
            self._set(cv2.CAP_PROP_GAIN, gain, "gain", required=False)
            timeout = grab_timeout_s(exposure_s)
            what = f"read timeout {timeout:g} s"
            self._set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, 1000.0 * timeout, what, required=False)
        self._exposure_s = float(exposure_s)
        self._gain = float(gain)

    def flush(self) -> None:
        """Grab and discard `flush_frames` frames (stale buffers after a move)."""
        self._check_open()
        for _ in range(self.cfg.flush_frames):
            if not self._cap.grab():
                break

    def capture(self) -> Frame:
        """Read one frame; re-read (bounded) a frame identical to the previous one (stale buffer)."""
        self._check_open()
        for _ in range(self.cfg.stale_retries + 1):
            image = self._read()
            digest = _digest(image)
            constant = image.size > 0 and image.min() == image.max()
            if constant or digest != self._last_digest:
                self._last_digest = digest
                return self._frame(image)
            self.stale_rejected += 1
        raise RigError(
            f"camera {self.cfg.device!r}: frame identical to the previous one after "
            f"{self.cfg.stale_retries + 1} reads (stale buffer)",
            kind="stale-frame",
            transient=True,
        )

    def identity(self) -> dict[str, Any]:
        """Device, backend, frame size, FOURCC and the settings the driver refused."""
        out: dict[str, Any] = {
            "backend": "opencv",
            "device": self.cfg.device,
            "sequence": self.is_sequence,
            "refused": list(self._refused),
        }
        if not self._closed:
            cv2 = self._cv2
            out["api"] = self._cap.getBackendName()
            out["width"] = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            out["height"] = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        out["fourcc"] = self.cfg.fourcc
        return out

    def close(self) -> None:
        """Release the device; safe to call twice."""
        if not self._closed:
            self._closed = True
            self._cap.release()

    def __enter__(self) -> OpenCVCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _check_open(self) -> None:
        if self._closed:
            raise RigError(f"camera {self.cfg.device!r} is closed", kind="closed")

    def _read(self) -> np.ndarray:
        ok, image = self._cap.read()
        if not ok or image is None:
            if self.is_sequence:
                raise RigError(
                    f"camera {self.cfg.device!r}: image sequence exhausted or unreadable",
                    kind="dropped-frame",
                    transient=False,
                )
            raise RigError(
                f"camera {self.cfg.device!r}: no frame within {grab_timeout_s(self._exposure_s):g} s "
                f"(exposure {self._exposure_s:g} s)",
                kind="dropped-frame",
                transient=True,
            )
        if image.dtype not in (np.uint8, np.uint16) or image.ndim not in (2, 3) or image.size == 0:
            raise RigError(
                f"camera {self.cfg.device!r}: unexpected frame {image.dtype} {image.shape}",
                kind="invalid-frame",
                transient=True,
            )
        if max(image.shape[:2]) > MAX_SIDE_PX:
            raise RigError(
                f"camera {self.cfg.device!r}: absurd frame size {image.shape}",
                kind="invalid-frame",
                transient=False,
            )
        if image.ndim == 3 and image.shape[2] == 4:
            image = image[:, :, :3]
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim == 3 and image.shape[2] == 3 and _is_gray(image):
            image = np.ascontiguousarray(image[:, :, 0])
        return image

    def _frame(self, bgr: np.ndarray) -> Frame:
        cv2 = self._cv2
        ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise RigError(
                f"camera {self.cfg.device!r}: PNG encoding failed", kind="invalid-frame", transient=True
            )
        pixels = bgr if bgr.ndim == 2 else np.ascontiguousarray(bgr[:, :, ::-1])
        sixteen = bgr.dtype == np.uint16
        pixel_format = self.cfg.pixel_format or ("linear16" if sixteen else "srgb8")
        full = 65535 if sixteen else 255
        self.frames_captured += 1
        meta = {
            "pixel_format": pixel_format,
            "black_level": self.cfg.black_level,
            "white_level": self.cfg.white_level or full,
            "exposure_s": self._exposure_s,
            "gain": self._gain,
            "channels": 1 if pixels.ndim == 2 else 3,
            "width": int(pixels.shape[1]),
            "height": int(pixels.shape[0]),
            "source": "image-sequence" if self.is_sequence else "device",
        }
        return Frame(payload=png.tobytes(), suffix=".png", pixels=pixels, meta=meta)


def _device_api(cv2: Any) -> int:
    import sys

    return cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY


def _is_gray(image: np.ndarray) -> bool:
    """True when a 3-channel frame has identical channels (a gray PNG expanded by OpenCV)."""
    return bool(
        np.array_equal(image[:, :, 0], image[:, :, 1]) and np.array_equal(image[:, :, 0], image[:, :, 2])
    )


def _digest(image: np.ndarray) -> bytes:
    import hashlib

    return hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16).digest()
