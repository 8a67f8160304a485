"""The live loop on real-hardware backends: the Dynamixel driver against the pty emulator, with an
OpenCV image-sequence camera and with a raw-folder camera whose trigger drops a new DNG."""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

# real-time pty emulator on 2 shared cores: retried like the other pty tests
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=0.2)
pty_server = pytest.importorskip("sim.dxl.pty_server")

ROOT = Path(__file__).resolve().parents[2]
OPENCV_TEMPLATE = ROOT / "configs" / "rig-dynamixel-opencv.toml"
RAW_TEMPLATE = ROOT / "configs" / "rig-dynamixel-raw.toml"
RECT = (40, 30, 120, 90)  # x0, y0, x1, y1 of the bright sample in a 160 x 120 frame


def _stage(port: str) -> list[str]:
    return [f'stage.port="{port}"', "stage.timeout_s=0.05", "stage.retry_backoff_s=0.001"]


def _wait(live, predicate, timeout=20.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state, _ = live.snapshot()
        if state.get("frame", {}).get("seq", 0) > 0 and predicate(state):
            return state
        time.sleep(0.05)
    raise AssertionError(f"live state never satisfied the condition: {live.snapshot()[0].get('error')}")


def _scene(dtype, low, high, rng) -> np.ndarray:
    img = np.full((120, 160), low, dtype=np.float64) + rng.normal(0, 1.0, (120, 160))
    x0, y0, x1, y1 = RECT
    img[y0:y1, x0:x1] += high - low
    return np.clip(np.round(img), 0, np.iinfo(dtype).max).astype(dtype)


def _check_move(live) -> None:
    assert live.move(20.0) == 20.0
    state = _wait(live, lambda s: abs(s["angle_deg"] - 20.0) <= 0.2 and not s["moving"])
    assert state["target_deg"] == 20.0 and state["backends"]["stage"] == "dynamixel"


def test_dynamixel_and_opencv_sequence(tmp_path):
    from gonio.commands.live import open_live
    from gonio.config import load_config

    rng = np.random.default_rng(3)
    for i in range(4):
        grey = _scene(np.uint8, 10, 200, rng)
        cv2.imwrite(str(tmp_path / f"f_{i:03d}.png"), np.repeat(grey[:, :, None], 3, axis=2))
    with pty_server.start_device(dynamics="ideal", initial_deg=180.0) as dev:
        overrides = [*_stage(dev.port), f'camera.device="{tmp_path / "f_%03d.png"}"', "camera.flush_frames=0"]
        live = open_live(load_config(OPENCV_TEMPLATE, overrides))
        try:
            state = _wait(live, lambda s: True)
            assert state["pixel_format"] == "srgb8" and (state["width"], state["height"]) == (160, 120)
            x0, y0, x1, y1 = state["window"]["bbox"]
            assert state["window"]["source"] == "detected"
            assert abs(x0 - (RECT[0] + 8)) <= 2 and abs(x1 - (RECT[2] - 8)) <= 2
            # sRGB code 200 -> linear 0.578, exposure 0.01 s, gain 0 in the driver's units (taken as 1)
            expected = ((200 / 255 + 0.055) / 1.055) ** 2.4 / 0.01
            assert state["radiance"]["mean"] == pytest.approx(expected, rel=0.01)
            assert state["gain"] == 0.0  # shown in the driver's units
            _check_move(live)
        finally:
            live.close()
        assert dev.device.get("torque_enable") == 0


def test_dynamixel_and_raw_folder(tmp_path):
    from gonio.commands.live import open_live
    from gonio.config import load_config
    from sim.encode import encode_dng

    rng = np.random.default_rng(4)
    src = tmp_path / "shot.dng"
    src.write_bytes(
        encode_dng(_scene(np.uint16, 64, 2064, rng), black_level=64, white_level=4095, cfa_pattern="RGGB")
    )
    card = tmp_path / "card"
    card.mkdir()
    code = "import sys,shutil,time;shutil.copy(sys.argv[1], f'{sys.argv[2]}/IMG_{time.time_ns()}.dng')"
    trigger = shlex.join([sys.executable, "-c", code, str(src), str(card)])
    with pty_server.start_device(dynamics="ideal", initial_deg=180.0) as dev:
        overrides = [
            *_stage(dev.port),
            f'camera.folder="{card}"',
            f"camera.trigger_command={json.dumps(trigger)}",
            "camera.settle_s=0.05",
            "camera.timeout_s=10.0",
        ]
        live = open_live(load_config(RAW_TEMPLATE, overrides))
        try:
            state = _wait(live, lambda s: s["frame"]["seq"] >= 2)
            assert state["pixel_format"] == "raw" and state["black_level"] == 64.0
            assert state["window"]["source"] == "detected"
            # (2064 - 64) / (4095 - 64) full scale over 0.01 s at gain 1
            assert state["radiance"]["mean"] == pytest.approx(2000 / 4031 / 0.01, rel=0.01)
            assert state["saturated_fraction"] == 0.0
            _check_move(live)
        finally:
            live.close()
        assert dev.device.get("torque_enable") == 0
