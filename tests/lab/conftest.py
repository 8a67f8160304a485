"""Fixtures of the lab tests: an analysed simulated session, a live server on the simulated rig."""

from __future__ import annotations

import http.client
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SANDPAPER = ROOT / "configs" / "sim-sandpaper.toml"
# a quarter of the pixels, same framing: the sample fills the frame height as in the full config
SMALL = ["scene.sensor.width=320", "scene.sensor.height=240", "scene.geometry.mm_per_px=0.16"]


@pytest.fixture(scope="session")
def analysed_session(tmp_path_factory) -> Path:
    """A complete simulated sandpaper session (19 angles, 320 x 240) with analysis/report.json."""
    from gonio.cli import main

    session = tmp_path_factory.mktemp("lab") / "sandpaper"
    args = ["capture", str(SANDPAPER), "--out", str(session), "--quiet"]
    for s in SMALL:
        args += ["--set", s]
    assert main(args) == 0
    assert main(["analyze", str(session), "--models", "lambert,corrected-bk"]) == 0
    assert (session / "analysis" / "report.json").is_file()
    return session


def http_request(
    port: int,
    method: str,
    path: str,
    headers: dict | None = None,
    body: bytes | None = None,
    host: str | None = None,
) -> tuple[int, dict, bytes]:
    """One request with the path sent exactly as given (no normalisation) and a chosen Host."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    try:
        conn.request(
            method, path, body=body, headers={"Host": host or f"127.0.0.1:{port}", **(headers or {})}
        )
        r = conn.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        conn.close()


class RunningServer:
    """A LiveServer on the simulated rig, serving from a thread."""

    def __init__(self, overrides: list[str]) -> None:
        from gonio.commands.live import open_live
        from gonio.config import load_config
        from gonio.live.server import LiveServer

        self.live = open_live(load_config(SANDPAPER, overrides))
        self.server = LiveServer(self.live, "127.0.0.1", 0)
        self.port, self.token = self.server.port, self.server.token
        self.thread = threading.Thread(target=self.server.serve, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.server.started:
            assert time.monotonic() < deadline, "live server did not start"
            time.sleep(0.02)

    def wait_for(self, predicate, timeout: float = 20.0) -> dict:
        """Poll /api/state until predicate(state) holds; returns that state."""
        import json

        deadline = time.monotonic() + timeout
        state: dict = {}
        while time.monotonic() < deadline:
            status, _, body = http_request(self.port, "GET", f"/api/state?token={self.token}")
            if status == 200:
                state = json.loads(body)
                if state.get("frame", {}).get("seq", 0) > 0 and predicate(state):
                    return state
            time.sleep(0.05)
        raise AssertionError(
            f"state never satisfied the condition; last state angle "
            f"{state.get('angle_deg')}, error {state.get('error')}"
        )

    def close(self) -> None:
        self.server.stop()
        self.thread.join(timeout=30)
        self.live.close()


@pytest.fixture(scope="module")
def live_server():
    """A live server on the simulated sandpaper rig (320 x 240)."""
    srv = RunningServer(SMALL)
    try:
        yield srv
    finally:
        srv.close()


@pytest.fixture(name="http")
def http_fixture():
    """The raw-path HTTP request helper (`http_request`)."""
    return http_request
