"""`gonio live`: the HTTP interface and its access checks, on the simulated rig (real server)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SANDPAPER = ROOT / "configs" / "sim-sandpaper.toml"
JSON = {"Content-Type": "application/json"}


def get(srv, http, path, **kw):
    return http(srv.port, "GET", path, **kw)


def post(srv, http, path, body, headers=None):
    return http(srv.port, "POST", path, headers=headers, body=json.dumps(body).encode())


def auth(srv, **extra):
    return {"X-Gonio-Token": srv.token, **JSON, **extra}


def test_state_has_the_documented_fields(live_server, http):
    state = live_server.wait_for(lambda s: True)
    for key in (
        "angle_deg",
        "exposure_s",
        "saturated_fraction",
        "window",
        "black_fraction",
        "histogram",
        "radiance",
        "gain",
        "limits_deg",
        "frame",
    ):
        assert key in state, key
    assert state["exposure_s"] == pytest.approx(0.01)
    assert state["window"]["source"] == "detected"
    assert state["radiance"]["valid"] is True and state["radiance"]["mean"] > 0
    assert sum(state["histogram"]["counts"]) == 320 * 240
    assert state["error"] is None


def test_frame_png_is_the_frame_with_its_overlay(live_server, http):
    import cv2

    live_server.wait_for(lambda s: True)
    status, headers, body = get(live_server, http, f"/api/frame.png?token={live_server.token}")
    assert status == 200 and headers["content-type"] == "image/png"
    assert headers["cache-control"] == "no-store" and headers["referrer-policy"] == "no-referrer"
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (240, 320, 3)
    green = (img[:, :, 1] == 255) & (img[:, :, 0] == 0) & (img[:, :, 2] == 0)
    assert green.sum() > 100  # the window outline is drawn


def test_frames_keep_coming(live_server):
    first = live_server.wait_for(lambda s: True)["frame"]["seq"]
    later = live_server.wait_for(lambda s: s["frame"]["seq"] >= first + 3)
    assert later["frame"]["fps"] > 0


def test_move_and_step_move_the_stage(live_server, http):
    status, _, body = post(live_server, http, "/api/move", {"angle_deg": 30}, auth(live_server))
    assert status == 200, body
    assert json.loads(body)["target_deg"] == 30.0
    state = live_server.wait_for(lambda s: abs(s["angle_deg"] - 30) <= 0.2 and not s["moving"])
    assert state["target_deg"] == 30.0
    assert abs(live_server.live.rig.stage.angle() - 30) <= 0.2
    status, _, body = post(live_server, http, "/api/move", {"step_deg": -5}, auth(live_server))
    assert status == 200 and json.loads(body)["target_deg"] == 25.0
    live_server.wait_for(lambda s: abs(s["angle_deg"] - 25) <= 0.2 and not s["moving"])


@pytest.mark.parametrize(
    "body, fragment",
    [
        ({"angle_deg": 120}, "outside the stage limits"),
        ({"angle_deg": "30"}, "finite number"),
        ({"angle_deg": None}, "finite number"),
        ({"speed": 3}, "angle_deg"),
        ([30], "JSON object"),
    ],
)
def test_bad_moves_are_refused_with_a_reason(live_server, http, body, fragment):
    status, _, data = post(live_server, http, "/api/move", body, auth(live_server))
    assert status == 400
    assert fragment in json.loads(data)["error"]


def test_exposure_and_gain_are_set(live_server, http):
    status, _, body = post(
        live_server, http, "/api/camera", {"exposure_s": 0.005, "gain": 2.0}, auth(live_server)
    )
    assert status == 200, body
    state = live_server.wait_for(lambda s: s["exposure_s"] == 0.005 and s["gain"] == 2.0)
    assert state["radiance"]["mean"] > 0
    status, _, body = post(live_server, http, "/api/camera", {"exposure_s": -1}, auth(live_server))
    assert status == 400 and "exposure" in json.loads(body)["error"]
    post(live_server, http, "/api/camera", {"exposure_s": 0.01, "gain": 1.0}, auth(live_server))


def test_no_token_is_refused(live_server, http):
    for path in ("/", "/api/state", "/api/frame.png", "/static/live.js"):
        status, _, body = get(live_server, http, path)
        assert status == 401, path
        assert b"token" in body
    status, _, _ = post(live_server, http, "/api/move", {"angle_deg": 10}, JSON)
    assert status == 401


def test_wrong_token_is_refused(live_server, http):
    wrong = live_server.token[:-1] + ("A" if live_server.token[-1] != "A" else "B")
    assert get(live_server, http, f"/api/state?token={wrong}")[0] == 403
    assert get(live_server, http, "/api/state", headers={"X-Gonio-Token": wrong})[0] == 403
    status, _, _ = post(live_server, http, "/api/move", {"angle_deg": 10}, {"X-Gonio-Token": wrong, **JSON})
    assert status == 403


def test_a_state_change_needs_the_header_token_and_json(live_server, http):
    status, _, body = post(live_server, http, f"/api/move?token={live_server.token}", {"angle_deg": 10}, JSON)
    assert status == 403 and b"X-Gonio-Token" in body
    status, _, _ = http(
        live_server.port,
        "POST",
        "/api/move",
        body=b"angle_deg=10",
        headers={"X-Gonio-Token": live_server.token, "Content-Type": "application/x-www-form-urlencoded"},
    )
    assert status == 415
    status, _, _ = get(live_server, http, f"/api/move?token={live_server.token}")
    assert status == 405


@pytest.mark.parametrize(
    "extra",
    [
        {"Origin": "http://evil.example"},
        {"Origin": "null"},
        {"Origin": "http://127.0.0.1:1"},
        {"Sec-Fetch-Site": "cross-site"},
    ],
)
def test_a_foreign_origin_is_refused(live_server, http, extra):
    before = live_server.live.rig.stage.angle()
    status, _, body = post(live_server, http, "/api/move", {"angle_deg": 60}, auth(live_server, **extra))
    assert status == 403, body
    time.sleep(0.2)
    assert live_server.live._target != 60.0 and abs(live_server.live.rig.stage.angle() - before) < 1


def test_own_origin_is_accepted(live_server, http):
    origin = {"Origin": f"http://127.0.0.1:{live_server.port}", "Sec-Fetch-Site": "same-origin"}
    status, _, body = post(live_server, http, "/api/move", {"angle_deg": 20}, auth(live_server, **origin))
    assert status == 200, body


@pytest.mark.parametrize("host", ["evil.example", "evil.example:{port}", "127.0.0.1.nip.io:{port}", ""])
def test_a_foreign_host_header_is_refused(live_server, http, host):
    """DNS rebinding: a page of another site whose name now resolves to 127.0.0.1 sends its name."""
    status, _, _ = get(
        live_server,
        http,
        f"/api/state?token={live_server.token}",
        host=host.format(port=live_server.port) or " ",
    )
    assert status in (400, 421)


def test_localhost_host_header_is_accepted(live_server, http):
    status, _, _ = get(
        live_server, http, f"/api/state?token={live_server.token}", host=f"localhost:{live_server.port}"
    )
    assert status == 200


@pytest.mark.parametrize(
    "path",
    [
        "/static/../server.py",
        "/static/%2e%2e/server.py",
        "/static/..%2fserver.py",
        "/static/..%2f..%2fcli.py",
        "/static/%2e%2e%2f%2e%2e%2fconfig.py",
        "/static//etc/passwd",
        "/static/../../../../etc/passwd",
        "/static/%2fetc%2fpasswd",
    ],
)
def test_static_files_cannot_escape_their_folder(live_server, http, path):
    status, _, body = get(live_server, http, f"{path}?token={live_server.token}")
    assert status in (400, 404), (path, status)
    assert b"import" not in body and b"root:" not in body


def test_static_files_are_served(live_server, http):
    status, headers, body = get(live_server, http, f"/static/live.js?token={live_server.token}")
    assert status == 200 and b"X-Gonio-Token" in body
    status, _, page = get(live_server, http, f"/?token={live_server.token}")
    assert status == 200 and live_server.token.encode() in page and b"{{TOKEN}}" not in page


def test_close_switches_the_torque_off():
    from gonio.commands.live import open_live
    from gonio.config import load_config

    live = open_live(
        load_config(
            SANDPAPER, ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]
        )
    )
    servo = live.rig.stage.servo
    assert servo.torque is True
    live.close()
    assert servo.torque is False and live.torque is False


def _gonio(*args):
    return subprocess.Popen(
        [sys.executable, "-m", "gonio", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def test_cli_prints_the_url_first_and_ctrl_c_stops_with_torque_off():
    proc = _gonio(
        "live",
        str(SANDPAPER),
        "--port",
        "0",
        *sum(
            (
                ["--set", s]
                for s in [
                    "scene.sensor.width=160",
                    "scene.sensor.height=120",
                    "scene.geometry.mm_per_px=0.32",
                ]
            ),
            [],
        ),
    )
    try:
        first = proc.stdout.readline().strip()
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=[A-Za-z0-9_-]{43}", first), first
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "torque off" in err
    assert "Traceback" not in err and "INFO" not in err


def test_cli_refuses_a_non_loopback_host_without_the_flag():
    proc = _gonio("live", str(SANDPAPER), "--host", "0.0.0.0", "--port", "0")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert out == "" and "--allow-remote" in err and len(err.strip().splitlines()) == 1


def test_cli_warns_on_a_non_loopback_host_with_the_flag():
    proc = _gonio(
        "live",
        str(SANDPAPER),
        "--host",
        "0.0.0.0",
        "--allow-remote",
        "--port",
        "0",
        "--set",
        "scene.sensor.width=160",
        "--set",
        "scene.sensor.height=120",
    )
    try:
        first = proc.stdout.readline().strip()
        assert first.startswith("http://") and "?token=" in first
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert "WARNING" in err and "not loopback" in err


def test_state_has_the_fields_before_the_first_frame():
    """The keys are there (null) until a frame arrives: a client never meets a missing key."""
    from gonio.live.rig_loop import LiveRig
    from rig.protocols import Rig

    class SlowCamera:
        def configure(self, exposure_s, gain): ...
        def flush(self): ...
        def capture(self):
            time.sleep(0.05)
            raise RigError("no frame yet", kind="timeout", transient=True)

        def identity(self):
            return {}

        def close(self): ...

    from gonio.backends import build_rig
    from gonio.config import load_config
    from rig.protocols import RigError

    cfg = load_config(SANDPAPER)
    rig = build_rig(cfg)
    live = LiveRig(Rig(rig.stage, SlowCamera(), rig.clock), cfg.analysis, {"stage": "sim", "camera": "test"})
    live.start()
    try:
        state = live.snapshot()[0]
        for key in ("angle_deg", "exposure_s", "saturated_fraction", "window"):
            assert key in state
        assert state["angle_deg"] == 0.0 and state["frame"]["seq"] == 0
        time.sleep(0.3)
        assert "no frame yet" in live.snapshot()[0]["error"]
    finally:
        live.close()
