"""gonio.bluesky: goniorig's stage and camera in a bluesky RunEngine, on the simulated rig."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bluesky", reason="bluesky not installed (pip install goniorig[bluesky])")
pytest.importorskip("ophyd_async", reason="ophyd-async not installed (pip install goniorig[bluesky])")

ROOT = Path(__file__).resolve().parents[2]
SANDPAPER = ROOT / "configs" / "sim-sandpaper.toml"
SMALL = ["scene.sensor.width=320", "scene.sensor.height=240", "scene.geometry.mm_per_px=0.16"]


@pytest.fixture
def devices():
    from gonio.bluesky import make_devices

    stage, camera = make_devices(SANDPAPER, SMALL)
    try:
        yield stage, camera
    finally:
        stage.close()


def test_scan_gives_19_events_with_angles_and_means(devices, analysed_session):
    from bluesky import RunEngine
    from bluesky.plans import scan
    from ophyd_async.plan_stubs import ensure_connected

    stage, camera = devices
    docs = []
    RE = RunEngine({})
    RE.subscribe(lambda name, doc: docs.append((name, doc)))
    RE(ensure_connected(stage, camera))
    RE(scan([camera], stage, 0, 90, 19))
    events = [d for n, d in docs if n == "event"]
    assert len(events) == 19
    angles = np.array([e["data"]["stage-readback"] for e in events])
    means = np.array([e["data"]["camera-mean"] for e in events])
    stderr = np.array([e["data"]["camera-stderr"] for e in events])
    valid = np.array([e["data"]["camera-valid"] for e in events])
    # settled within [plan] tolerance_deg (0.2) of the planned angles
    assert np.all(np.abs(angles - np.linspace(0, 90, 19)) <= 0.2)
    frame = events[0]["data"]["camera-frame"]
    assert np.asarray(frame).shape == (240, 320)
    (descriptor,) = [d for n, d in docs if n == "descriptor"]
    assert descriptor["data_keys"]["camera-frame"]["shape"] == [240, 320]
    assert descriptor["data_keys"]["stage-readback"]["units"] == "deg"
    # the means are the analysis' radiance of the same scene (another noise draw): within
    # 5 combined standard errors + 1 % (tolerance fixed before the comparison was run)
    report = json.loads((analysed_session / "analysis" / "report.json").read_text())
    ref = {m["angle_deg"]: m for m in report["measurements"]}
    compared = 0
    for a, m, s, ok in zip(np.linspace(0, 90, 19), means, stderr, valid, strict=True):
        r = ref[float(a)]
        if ok and r["valid"]:
            bound = 5 * np.hypot(s, r["radiance_stderr"]) + 0.01 * r["radiance"]
            assert abs(m - r["radiance"]) <= bound, (a, m, r["radiance"])
            compared += 1
    assert compared >= 12
    assert means[0] > means[6] > means[12] > 0


def test_a_move_outside_the_limits_fails_the_plan(devices):
    from bluesky import RunEngine
    from bluesky.plan_stubs import mv
    from bluesky.utils import FailedStatus
    from ophyd_async.plan_stubs import ensure_connected

    from rig.protocols import RigError

    stage, camera = devices
    RE = RunEngine({})
    RE(ensure_connected(stage, camera))
    with pytest.raises(FailedStatus) as info:
        RE(mv(stage, 120))
    cause = info.value.__cause__
    assert isinstance(cause, RigError) and cause.kind == "out-of-range"
    assert "outside the stage limits" in str(cause)


def test_devices_are_ophyd_async_devices_with_the_signals():
    from bluesky.protocols import Movable, Readable, Triggerable

    from gonio.bluesky import make_devices

    stage, camera = make_devices(SANDPAPER, SMALL)
    try:
        assert isinstance(stage, Movable) and isinstance(stage, Readable)
        assert isinstance(camera, Triggerable) and isinstance(camera, Readable)
        for name in ("readback", "setpoint", "velocity"):
            assert hasattr(stage, name)
        assert stage._handle.rig is None  # nothing opened before connect
    finally:
        stage.close()


def test_a_bad_config_is_one_clear_error(tmp_path):
    from gonio.bluesky import make_devices

    bad = tmp_path / "bad.toml"
    bad.write_text(SANDPAPER.read_text().replace('dynamics = "ideal"', 'dynamics = "ideal"\nspeed = 3'))
    with pytest.raises(ValueError, match="stage.speed"):
        make_devices(bad)
