"""Schemas of the real hardware backends: `[stage] backend = "dynamixel"`, `[camera] backend =
"opencv" | "raw-folder"`. Angles in degrees."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt

BAUDRATES = (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)  # X-series Baud Rate 0..7


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DynamixelStageConfig(_Strict):
    """A Dynamixel X-series servo over Protocol 2.0.

    Angles: servo_deg = zero_offset_deg + gear_ratio * sample_deg, where servo_deg is the servo's
    own position (4096 pulses per turn, 0 deg = pulse 0) and gear_ratio counts servo turns per
    sample turn. In position mode (operating mode 3) the limits must map into pulses 0..4095.
    """

    backend: Literal["dynamixel"]
    port: str = "/dev/ttyUSB0"
    baudrate: Literal[9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000] = 57600
    id: int = Field(1, ge=0, le=252)
    gear_ratio: PositiveFloat = 1.0
    zero_offset_deg: float = 0.0
    min_deg: float = 0.0
    max_deg: float = 90.0
    profile_velocity_deg_s: PositiveFloat = 30.0
    profile_acceleration_deg_s2: PositiveFloat = 300.0
    retries: int = Field(3, ge=0, le=20)
    timeout_s: PositiveFloat = 0.1
    retry_backoff_s: float = Field(0.01, ge=0.0, le=1.0)
    reboot_timeout_s: PositiveFloat = 3.0
    reboot_on_alert: bool = False  # on connect, REBOOT a servo that reports a hardware alert


class OpenCVCameraConfig(_Strict):
    """A UVC/V4L2 camera (device index or path) or an image sequence ("frame_%03d.png").

    exposure_s in seconds (V4L2 takes 100 us units); fourcc "Y16 " asks for 16-bit frames;
    pixel_format None means "srgb8" for 8-bit frames and "linear16" for 16-bit frames;
    white_level None means the full scale of the frame's dtype.
    """

    backend: Literal["opencv"]
    device: int | str = 0
    width: PositiveInt | None = None
    height: PositiveInt | None = None
    fourcc: str | None = None
    exposure_s: PositiveFloat = 0.01
    gain: float = Field(0.0, ge=0.0)
    wb_temperature_k: PositiveInt | None = 4600
    flush_frames: int = Field(5, ge=0, le=100)
    pixel_format: Literal["srgb8", "linear8", "linear16"] | None = None
    black_level: int = Field(0, ge=0, le=65534)
    white_level: PositiveInt | None = None
    stale_retries: int = Field(3, ge=0, le=50)


class RawFolderCameraConfig(_Strict):
    """A tethered camera that drops RAW files (DNG/NEF/CR2...) into a folder.

    trigger_command runs without a shell (split with shlex); the frame is the newest file matching
    `pattern` that appeared after the trigger and whose size stayed constant for settle_s seconds.
    """

    backend: Literal["raw-folder"]
    folder: str
    pattern: str = "*.dng"
    trigger_command: str | None = None
    timeout_s: PositiveFloat = 10.0
    settle_s: float = Field(0.2, ge=0.0)
    poll_s: PositiveFloat = 0.05
    trigger_timeout_s: PositiveFloat = 30.0
    exposure_s: PositiveFloat = 0.01
    gain: PositiveFloat = 1.0
