"""The top-level [geometry] section: validated, recorded in the session, read back by analyze;
the old scene.geometry.rig key is a clear one-line error; old sessions migrate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gonio.cli import main
from gonio.commands.analyze import session_geometry
from gonio.config import ConfigError, load_config

REPO = Path(__file__).resolve().parents[2]
SANDPAPER = REPO / "configs" / "sim-sandpaper.toml"


@pytest.mark.parametrize("config", sorted((REPO / "configs").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_config_states_its_geometry(config: Path) -> None:
    text = config.read_text()
    assert "[geometry]" in text and "rig =" in text.split("[geometry]", 1)[1].split("[", 1)[0]
    assert load_config(config).geometry.rig == "colocated"


def test_old_scene_geometry_rig_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"scene\.geometry\.rig: moved to the top-level \[geometry\]"):
        load_config(SANDPAPER, ['scene.geometry.rig="bistatic"'])
    with pytest.raises(ConfigError, match=r"scene\.geometry\.camera_angle_deg: moved"):
        load_config(SANDPAPER, ["scene.geometry.camera_angle_deg=22.5"])


def test_geometry_values_are_checked() -> None:
    with pytest.raises(ConfigError, match="geometry.rig"):
        load_config(SANDPAPER, ['geometry.rig="sideways"'])
    with pytest.raises(ConfigError, match="camera_angle_deg"):
        load_config(SANDPAPER, ['geometry.rig="bistatic"', "geometry.camera_angle_deg=95"])
    with pytest.raises(ConfigError, match="only used with rig = 'bistatic'"):
        load_config(SANDPAPER, ["geometry.camera_angle_deg=22.5"])


def test_cli_exits_2_for_the_old_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        ["capture", str(SANDPAPER), "--out", str(tmp_path / "s"), "--set", 'scene.geometry.rig="bistatic"']
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "scene.geometry.rig: moved" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()


def test_session_records_the_geometry_and_reads_it_back(tmp_path: Path) -> None:
    from gonio.backends import capture_config

    cfg = load_config(
        SANDPAPER,
        [
            "scene.sensor.width=80",
            "scene.sensor.height=60",
            "scene.geometry.mm_per_px=0.8",
            "plan.step=30",
            'geometry.rig="bistatic"',
            "geometry.camera_angle_deg=22.5",
        ],
    )
    capture_config(cfg, tmp_path / "s")
    start = json.loads((tmp_path / "s" / "manifest.jsonl").read_text().splitlines()[0])
    assert start["config"]["geometry"] == {"rig": "bistatic", "camera_angle_deg": 22.5}
    assert start["rig"]["camera"]["rig"] == "bistatic"
    geo, note = session_geometry(start["config"])
    assert (geo.rig, geo.camera_angle_deg, note) == ("bistatic", 22.5, None)


def test_sessions_without_geometry_read_as_colocated_or_migrate() -> None:
    geo, note = session_geometry({"scene": {"geometry": {"projection": "orthographic"}}})
    assert geo.rig == "colocated" and "read as co-located" in note
    geo, note = session_geometry({"scene": {"geometry": {"rig": "bistatic", "camera_angle_deg": 30.0}}})
    assert (geo.rig, geo.camera_angle_deg) == ("bistatic", 30.0) and "scene.geometry.rig" in note
    geo, note = session_geometry({})
    assert geo.rig == "colocated"
