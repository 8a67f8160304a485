"""`gonio check-rig` on the shipped templates, against the pty Dynamixel and file-backed cameras."""

from __future__ import annotations

import argparse
import io
import json
import shlex
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gonio.commands import check_rig
from gonio.config import load_config
from rig.protocols import RigError

# The tests marked PTY_RETRY talk to the Dynamixel emulator through a pty in real time; on 2 shared
# cores the emulator thread can miss the SDK's packet timeout under load, so such a test is retried
# (twice; `-r R` in addopts lists every rerun in the summary). Nothing else is retried.
PTY_RETRY = pytest.mark.flaky(reruns=2, reruns_delay=0.2)

pty_server = pytest.importorskip("sim.dxl.pty_server")

ROOT = Path(__file__).resolve().parents[2]
OPENCV_TEMPLATE = ROOT / "configs" / "rig-dynamixel-opencv.toml"
RAW_TEMPLATE = ROOT / "configs" / "rig-dynamixel-raw.toml"


def _run(argv: list[str]) -> str:
    parser = argparse.ArgumentParser(prog="gonio")
    check_rig.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["check-rig", *argv])
    out = io.StringIO()
    assert args.run(args, out=out) == 0
    return out.getvalue()


def _fast(port: str) -> list[str]:
    return [
        "--set",
        f'stage.port="{port}"',
        "--set",
        "stage.timeout_s=0.05",
        "--set",
        "stage.retry_backoff_s=0.001",
    ]


def _sequence(folder: Path) -> str:
    rng = np.random.default_rng(5)
    for i in range(3):
        cv2.imwrite(str(folder / f"f_{i:03d}.png"), rng.integers(10, 200, size=(30, 40, 3), dtype=np.uint8))
    return str(folder / "f_%03d.png")


@pytest.mark.parametrize("template", [OPENCV_TEMPLATE, RAW_TEMPLATE])
def test_templates_validate_without_a_scene(template):
    cfg = load_config(template)
    assert cfg.scene is None and cfg.stage.backend == "dynamixel"
    assert cfg.camera.backend in ("opencv", "raw-folder")


@PTY_RETRY
def test_check_rig_reads_everything_and_moves_nothing(tmp_path):
    with pty_server.start_device(dynamics="ideal", initial_deg=183.0) as dev:
        goal_before = dev.device.get("goal_position")
        seq = _sequence(tmp_path)
        text = _run(
            [
                str(OPENCV_TEMPLATE),
                *_fast(dev.port),
                "--set",
                f'camera.device="{seq}"',
                "--set",
                "camera.flush_frames=0",
            ]
        )
        assert "model number 1020 (XM430-W350)" in text
        assert f"firmware {dev.device.get('firmware_version')}" in text
        present = float(text.split("present angle: ")[1].split()[0])
        assert abs(present - 3.0) <= 360 / 4096  # zero_offset_deg = 180 in the template
        assert "limits: 0.000 .. 90.000 deg" in text and "2048 .. 3072 pulses" in text
        assert "hardware error status: 0x00" in text
        assert "test frame: 30x40x3 uint8 srgb8" in text and "pixels: min" in text
        assert "move:" not in text
        assert dev.device.get("goal_position") == goal_before  # nothing moved
        assert dev.device.get("torque_enable") == 0  # closed: torque off


@PTY_RETRY
def test_check_rig_move_verifies_the_read_back(tmp_path):
    with pty_server.start_device(dynamics="ideal", initial_deg=180.0) as dev:
        text = _run([str(OPENCV_TEMPLATE), *_fast(dev.port), "--move", "45", "--no-frame"])
        line = next(ln for ln in text.splitlines() if "move:" in ln)
        assert "-> 45.000 deg, read back 45.0" in line
        assert abs(dev.device.get("present_position") - round(225 * 4096 / 360)) <= 1


@PTY_RETRY
def test_check_rig_refuses_a_move_beyond_the_limits(tmp_path):
    with pty_server.start_device(dynamics="ideal", initial_deg=180.0) as dev:
        with pytest.raises(RigError) as info:
            _run([str(OPENCV_TEMPLATE), *_fast(dev.port), "--move", "120", "--no-frame"])
        assert info.value.kind == "out-of-range"
        assert dev.device.get("torque_enable") == 0


@PTY_RETRY
def test_check_rig_raw_template_takes_and_decodes_a_test_frame(tmp_path):
    from sim.encode import encode_dng

    rng = np.random.default_rng(2)
    raw = (64 + rng.integers(0, 3000, size=(24, 32))).astype(np.uint16)
    src = tmp_path / "shot.dng"
    src.write_bytes(encode_dng(raw, black_level=64, white_level=4095, cfa_pattern="GRBG"))
    folder = tmp_path / "card"
    folder.mkdir()
    code = "import sys,shutil;shutil.copy(sys.argv[1], sys.argv[2])"
    trigger = shlex.join([sys.executable, "-c", code, str(src), str(folder / "IMG_0001.dng")])
    with pty_server.start_device(dynamics="ideal", initial_deg=180.0) as dev:
        text = _run(
            [
                str(RAW_TEMPLATE),
                *_fast(dev.port),
                "--set",
                f'camera.folder="{folder}"',
                "--set",
                f"camera.trigger_command={json.dumps(trigger)}",
                "--set",
                "camera.settle_s=0.05",
                "--set",
                "camera.timeout_s=5.0",
            ]
        )
    assert "test frame: 24x32 uint16 raw" in text
    assert f"{src.stat().st_size} bytes .dng" in text
    assert "CFA GRBG" in text and "IMG_0001.dng" in text
    assert f"max {int(raw.max())}" in text


def test_check_rig_counts_late_replies_and_names_the_setting():
    from sim.dxl.device import ReplyDelay

    with pty_server.start_device(dynamics="ideal", initial_deg=180.0,
                                 late=[ReplyDelay(0.15, first=4, count=2)]) as dev:
        text = _run([str(OPENCV_TEMPLATE), *_fast(dev.port), "--no-frame"])
        link = next(ln for ln in text.splitlines() if "link:" in ln)
        late = int(link.split("retries, ")[1].split()[0])
        assert late >= 1 and "stage.timeout_s = 0.05 s" in link, link
        assert "hardware error status: 0x00" in text


def test_check_rig_alert_points_at_reboot_and_reboot_clears_it():
    with pty_server.start_device(dynamics="ideal", initial_deg=180.0) as dev:
        dev.device.trip_alert("overheating")
        with pytest.raises(RigError, match=r"check-rig CONFIG --reboot.*stage.reboot_on_alert"):
            _run([str(OPENCV_TEMPLATE), *_fast(dev.port), "--no-frame"])
        text = _run([str(OPENCV_TEMPLATE), *_fast(dev.port), "--no-frame", "--reboot"])
        assert "hardware error status: 0x00" in text and "link:" in text
