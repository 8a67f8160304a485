"""A clean first install: SPDX license string with the setuptools that reads it; our own one-line
errors are not buried under third-party log lines."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_license_is_an_spdx_string_with_the_matching_setuptools_floor():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"
    requires = meta["build-system"]["requires"]
    floor = [r for r in requires if r.startswith("setuptools")]
    assert floor == ["setuptools>=77"]  # the first setuptools reading PEP 639 license expressions
    assert not any(k.lower().startswith("license ::") for k in meta["project"].get("classifiers", []))


def test_extras_name_the_bluesky_packages():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    extras = meta["project"]["optional-dependencies"]
    names = {r.split(">")[0].split("=")[0] for r in extras["bluesky"]}
    assert names == {"bluesky", "ophyd-async"}
    assert names <= {r.split(">")[0].split("=")[0] for r in extras["test"]}


def test_a_camera_that_will_not_open_is_one_line_of_ours(tmp_path):
    """OpenCV logs its own '[ WARN:0@...] global cap_v4l.cpp' lines for a device it cannot open."""
    config = (ROOT / "configs" / "sim-sandpaper.toml").read_text()
    config = config.replace('[camera]\nbackend = "sim"', '[camera]\nbackend = "opencv"\ndevice = 57')
    path = tmp_path / "cv.toml"
    path.write_text(config)
    proc = subprocess.run(
        [sys.executable, "-m", "gonio", "check-rig", str(path)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 3
    assert proc.stderr.strip().splitlines() == [
        "gonio check-rig: hardware fault (camera-open): camera: cannot open 57 with OpenCV"
    ]
