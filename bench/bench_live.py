"""`gonio live` frame rate on the simulated rig, and `gonio export` sizes and times.

Live: `configs/sim-sandpaper.toml` (640 x 480, 12-bit PNG frames) served by `gonio.live` on
loopback; a client polls `/api/state` and fetches `/api/frame.png` whenever a new frame is
published, as the page does, for DURATION_S seconds. Reported: frames published per second by the
rig loop, distinct frames fetched per second by the client, and the median time of each step of
one frame (capture = render + sensor + PNG encode of the simulated camera; measure = linearise,
window detection and statistics; overlay PNG). Target (issue 14): at least 2 frames/s.

Export: one capture of the same config (19 frames) analysed with two models, then each format
written once to a temporary folder: wall time and file size.
"""

from __future__ import annotations

import http.client
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from figures import figure, save  # noqa: E402  (bench/figures.py)

CONFIG = HERE.parent / "configs" / "sim-sandpaper.toml"
DURATION_S = 10.0
TARGET_FPS = 2.0


def _get(port: int, path: str) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    try:
        conn.request("GET", path)
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


def _live() -> dict:
    from gonio.commands.live import open_live
    from gonio.config import load_config
    from gonio.live.server import LiveServer

    live = open_live(load_config(CONFIG))
    server = LiveServer(live, "127.0.0.1", 0)
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    while not server.server.started:
        time.sleep(0.02)
    q = f"?token={server.token}"
    seen, fetched, t0 = set(), 0, time.monotonic()
    seq0 = None
    while time.monotonic() - t0 < DURATION_S:
        status, body = _get(server.port, "/api/state" + q)
        seq = json.loads(body)["frame"]["seq"] if status == 200 else 0
        if seq0 is None and seq:
            seq0, t_first = seq, time.monotonic()
        if seq and seq not in seen:
            if _get(server.port, "/api/frame.png" + q)[0] == 200:
                seen.add(seq)
                fetched += 1
        time.sleep(0.05)
    last = json.loads(_get(server.port, "/api/state" + q)[1])["frame"]["seq"]
    elapsed = time.monotonic() - t_first
    server.stop()
    thread.join(timeout=30)
    # per-step timing on the same rig, loop stopped
    from gonio.live.view import display_image, encode_png, measure_frame, overlay

    rig, analysis = live.rig, live.analysis
    live._stop.set()
    live._thread.join(timeout=30)
    steps: dict[str, list[float]] = {"capture": [], "measure": [], "overlay png": []}
    for _ in range(10):
        a = time.perf_counter()
        frame = rig.camera.capture()
        b = time.perf_counter()
        m = measure_frame(frame.pixels, frame.meta, rig.stage.angle(), analysis)
        c = time.perf_counter()
        encode_png(overlay(display_image(frame.pixels, m.signal, frame.meta), m.saturated, m.window.mask))
        d = time.perf_counter()
        steps["capture"].append(b - a)
        steps["measure"].append(c - b)
        steps["overlay png"].append(d - c)
    live.close()
    return {
        "published_fps": (last - seq0) / elapsed if seq0 else 0.0,
        "fetched_fps": (fetched - 1) / elapsed if seq0 else 0.0,
        "steps_ms": {k: 1e3 * statistics.median(v) for k, v in steps.items()},
    }


def _export() -> list[tuple[str, float, int]]:
    from gonio.cli import main as gonio
    from gonio.export import load_input, write_csv, write_netcdf, write_nexus

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "s"
        assert gonio(["capture", str(CONFIG), "--out", str(session), "--quiet"]) == 0
        assert gonio(["analyze", str(session), "--models", "lambert,corrected-bk"]) == 0
        frames_bytes = sum(p.stat().st_size for p in (session / "frames").iterdir())
        rows.append(("session frames/ (19 PNG)", 0.0, frames_bytes))
        for name, fn, ext in (("nexus", write_nexus, "nxs"), ("netcdf", write_netcdf, "nc"),
                              ("csv", write_csv, "csv")):
            out = Path(tmp) / f"x.{ext}"
            t0 = time.perf_counter()
            fn(load_input(session, frames=name != "csv"), out)
            rows.append((name, time.perf_counter() - t0, out.stat().st_size))
    return rows


def main() -> tuple[str, list[dict]]:
    """Run both parts; the Markdown section and its figures (bench/figures.py)."""
    live = _live()
    export = _export()
    met = live["fetched_fps"] >= TARGET_FPS
    lines = [
        "## Live page frame rate and export sizes",
        "",
        f"Live: `configs/sim-sandpaper.toml` (640 x 480, 12-bit), served on loopback; a client polls "
        f"the state and fetches each new frame.png for {DURATION_S:.0f} s (the page's own loop). "
        "Timings on a shared 2-core machine are upper bounds.",
        "",
        "| frames published by the rig loop [1/s] | distinct frames fetched by the client [1/s] | target |",
        "|---|---|---|",
        f"| {live['published_fps']:.2f} | {live['fetched_fps']:.2f} | >= {TARGET_FPS:g} /s: "
        f"{'met' if met else 'NOT met'} |",
        "",
        "Median time per frame, by step: "
        + ", ".join(f"{k} {v:.0f} ms" for k, v in live["steps_ms"].items()) + ".",
        "",
        "Export of one 19-frame session of the same config (analysed with lambert and corrected-bk), "
        "frames included in NeXus and NetCDF (gzip level 1, one chunk per frame):",
        "",
        "| output | time [s] | size [kB] |",
        "|---|---|---|",
    ]
    for name, seconds, size in export:
        lines.append(f"| {name} | {seconds:.2f} | {size / 1e3:.1f} |" if seconds else
                     f"| {name} | – | {size / 1e3:.1f} |")
    timed = [(name, seconds) for name, seconds, _ in export if seconds]
    figs = [
        figure("live page frame rate", live["fetched_fps"], "frames/s",
               f"distinct frames fetched per second by a client polling /api/state and fetching each new "
               f"/api/frame.png over {DURATION_S:g} s, configs/sim-sandpaper.toml (640 x 480) on loopback",
               f">= {TARGET_FPS:g} frames/s", met),
        figure("export time", (min(t for _, t in timed), max(t for _, t in timed)), "s",
               "wall time of writing one 19-frame session's report with its frames as "
               + ", ".join(n for n, _ in timed)),
    ]
    return "\n".join(lines), figs


if __name__ == "__main__":
    result = main()
    save("live", result, HERE / "results")
    print(result[0])
