"""Replay: a recorded session served back reproduces its angles and frame checksums; CLI paths."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from acquisition.capture import capture
from acquisition.reader import read_session
from gonio.cli import main

TOML = """
[scene]
seed = 11
[scene.sensor]
width = 80
height = 60
supersampling = 1
[scene.geometry]
mm_per_px = 1.5
[stage]
backend = "sim"
dynamics = "motor"
[plan]
start = 0
stop = 30
step = 10
frames_per_angle = 2
settle_s = 0.05
reference_every = 2
return_sweep = true
"""


@pytest.fixture
def toml(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(TOML)
    return path


def test_replay_reproduces_angles_and_checksums(config, build_rig, tmp_path):
    cfg = config({"start": 0, "stop": 30, "step": 10, "frames_per_angle": 2, "reference_every": 2,
                  "return_sweep": True}, stage={"backend": "sim", "dynamics": "motor"})
    original = tmp_path / "original"
    capture(cfg, build_rig(cfg), original)
    replay_cfg = config(dict(cfg.plan.model_dump(mode="json")),
                        stage={"backend": "replay", "session": str(original)},
                        camera={"backend": "replay", "session": str(original)})
    rig = build_rig(replay_cfg)
    assert rig.stage.source is rig.camera.source  # one loaded session serves both
    result = capture(replay_cfg, rig, tmp_path / "replayed")
    assert result.status == "complete"
    a, b = read_session(original), read_session(tmp_path / "replayed")
    assert [(f.key, f.angle_deg, f.measured_deg, f.kind, f.sweep, f.sha256) for f in a.frames] == [
        (f.key, f.angle_deg, f.measured_deg, f.kind, f.sweep, f.sha256) for f in b.frames
    ]
    assert b.start["rig"]["stage"]["backend"] == "replay"
    assert b.start["rig"]["stage"]["session_id"] == a.session_id


def test_replay_of_a_session_missing_a_frame_aborts_naming_it(config, build_rig, tmp_path):
    cfg = config({"start": 0, "stop": 20})
    original = tmp_path / "original"
    capture(cfg, build_rig(cfg), original)
    read_session(original).frames[2].path.write_bytes(b"corrupt")
    replay_cfg = config(dict(cfg.plan.model_dump(mode="json")),
                        stage={"backend": "replay", "session": str(original)},
                        camera={"backend": "replay", "session": str(original)})
    result = capture(replay_cfg, build_rig(replay_cfg), tmp_path / "replayed")
    assert result.status == "aborted" and result.fault_kind == "dropped-frame"
    assert "step 2 repeat 0" in result.reason


def test_cli_capture_then_replay(toml, tmp_path, capsys):
    out = tmp_path / "s1"
    assert main(["capture", str(toml), "--out", str(out), "--set", "scene.seed=12", "--quiet"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed == [str(out)]
    data = read_session(out)
    assert data.status == "complete" and data.config["scene"]["seed"] == 12
    assert data.start["software"]["name"] == "goniorig" and data.ground_truth["seed"] == 12
    assert main(["replay", str(out), "--out", str(tmp_path / "r1"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "angles and checksums match" in err
    # never overwrite: exit code 2, the session untouched
    before = (out / "manifest.jsonl").read_bytes()
    assert main(["capture", str(toml), "--out", str(out), "--quiet"]) == 2
    assert "never overwritten" in capsys.readouterr().err
    assert (out / "manifest.jsonl").read_bytes() == before


def test_cli_exit_codes_for_faults_resume_and_bad_input(toml, tmp_path, capsys):
    out = tmp_path / "s"
    code = main(["capture", str(toml), "--out", str(out), "--quiet",
                 "--set", "stage.faults.hardware_alert_at_deg=15.0"])
    assert code == 3
    assert read_session(out).status == "aborted"
    assert main(["capture", str(toml), "--resume", str(out), "--quiet"]) == 0
    data = read_session(out)
    assert data.status == "complete" and len(data.frames) == len(data.steps)
    assert main(["capture", str(toml), "--resume", str(tmp_path / "none"), "--quiet"]) == 2
    assert main(["capture", str(toml), "--out", str(tmp_path / "x"), "--set", "plan.stpe=3"]) == 2
    assert "did you mean" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["replay", str(tmp_path / "none")]) == 2


def test_cli_replay_refuses_a_session_with_a_bad_manifest(toml, tmp_path, capsys):
    out = tmp_path / "s"
    main(["capture", str(toml), "--out", str(out), "--quiet"])
    (out / "manifest.jsonl").write_text(json.dumps({"type": "frame"}) + "\n")
    assert main(["replay", str(out), "--out", str(tmp_path / "r")]) == 2
    assert "not a start record" in capsys.readouterr().err


def test_cli_default_session_folder_is_under_sessions(toml, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["capture", str(toml), "--quiet", "--set", "plan.stop=10"]) == 0
    printed = capsys.readouterr().out.strip()
    assert printed.startswith("sessions/") and printed.endswith("-rig")
    assert read_session(tmp_path / printed).status == "complete"


def test_cli_dry_run_moves_nothing_and_refuses_angles_beyond_the_limits(toml, tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["capture", str(toml), "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "reference" in text and "return" in text and "frames" in text
    assert not out.exists()
    code = main(["capture", str(toml), "--out", str(out), "--dry-run",
                 "--set", "plan.reference_angle_deg=-5"])
    assert code == 2 and "outside the stage limits" in capsys.readouterr().err
    assert not out.exists()


def test_a_simulated_capture_imports_no_hardware_library(toml, tmp_path):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from gonio.cli import main\n"
        f"rc = main(['capture', {str(toml)!r}, '--out', {str(tmp_path / 's')!r}, '--quiet'])\n"
        "print(rc, sorted(m for m in ('dynamixel_sdk', 'cv2', 'rawpy', 'serial') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip().splitlines()[-1] == "0 []", out.stderr


KDC = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "raw" / "RAW_KODAK_DC50.KDC"


@pytest.mark.parametrize("suffix", [".kdc", ".KDC", ".crw", ".mrw", ".x3f", ".iiq", ".raf", ".rw2", ".nef",
                                    ".cr2", ".cr3", ".dng", ".arw", ".orf"])
def test_every_libraw_format_is_a_raw_frame(suffix):
    from acquisition.replay import is_raw_frame

    assert is_raw_frame(suffix)
    assert not is_raw_frame(".png") and not is_raw_frame(".tiff")
    assert is_raw_frame(".bin", {"pixel_format": "raw"})


def test_replay_decodes_a_real_kdc_frame_as_its_mosaic_not_its_thumbnail():
    from acquisition.replay import decode_pixels

    if not KDC.is_file():
        pytest.skip(f"real RAW file not found: {KDC}")
    pixels = decode_pixels(KDC.read_bytes(), ".KDC", "000_00_light_0.00deg.kdc", {"pixel_format": "raw"})
    assert pixels.shape == (512, 768) and pixels.dtype.name == "uint16"  # OpenCV: a 96x64 thumbnail
    assert decode_pixels(KDC.read_bytes(), ".kdc", "f.kdc").shape == (512, 768)  # by suffix alone


def test_replay_of_a_damaged_raw_frame_is_one_error_without_libraw_lines(capfd):
    from acquisition.replay import decode_pixels
    from rig.protocols import RigError

    if not KDC.is_file():
        pytest.skip(f"real RAW file not found: {KDC}")
    crw = KDC.parent / "exiftool_CanonRaw.crw"  # LibRaw prints "Unexpected end of file" for it
    with pytest.raises(RigError, match="replay: cannot decode f.crw as RAW"):
        decode_pixels(crw.read_bytes(), ".crw", "f.crw")
    assert capfd.readouterr().err == ""
