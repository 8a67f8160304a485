"""`gonio analyze` with damaged frames the reader cannot see (size and checksum re-recorded): one
damaged frame is left out with its file and angle, the rest is analysed (exit 0); when every angle
is invalid the terminal gives the reasons, not only "no model could be fitted"."""

from __future__ import annotations

import json
import shutil

import pytest


@pytest.fixture(scope="module")
def raw_session(tmp_path_factory, harness):
    return harness.make_session(tmp_path_factory.mktemp("damaged") / "raw", raw=True)


def test_one_damaged_raw_frame_is_excluded_and_named_on_the_terminal(harness, raw_session, tmp_path):
    session = tmp_path / "s"
    shutil.copytree(raw_session, session)
    name = harness.frame_file(session, harness.K).name
    harness.replace_frame(session, harness.K, harness._raw_edit(session, harness.K, "zero-block"))
    rc, out, err = harness.run_cli(["analyze", str(session), "--out", str(tmp_path / "r")])
    assert rc == 0, err
    lines = [line for line in err.splitlines() if line.startswith("warning: frame excluded: ")]
    assert lines == [f"warning: frame excluded: {name} (light, 15 deg): all-zero 16x16 block at column 48, "
                     "row 32: zero-filled or truncated pixel data"], err
    assert "best model" in out and "Traceback" not in err
    report = json.loads((tmp_path / "r" / "report.json").read_text())
    assert any(w.startswith(f"frame excluded: {name}") for w in report["warnings"])


def test_every_angle_invalid_prints_the_reasons(harness, raw_session, tmp_path):
    session = tmp_path / "s"
    shutil.copytree(raw_session, session)
    data = json.loads("[" + ",".join((session / "manifest.jsonl").read_text().splitlines()) + "]")
    frames = [r for r in data if r.get("type") == "frame"]
    for k in range(len(frames)):
        harness.replace_frame(session, k, bytes(200))  # every frame zero-filled
    rc, out, err = harness.run_cli(["analyze", str(session), "--out", str(tmp_path / "r")])
    assert rc == 0, err
    summary = next(line for line in out.splitlines() if line.startswith("no model could be fitted"))
    first = "no model could be fitted (0 deg: every frame excluded: 000_00_light_0.00deg.dng (light, 0 deg)"
    assert summary.startswith(first + ": LibRaw cannot decode it: "), summary
    assert "15 deg: every frame excluded: 003_00_light_15.00deg.dng (light, 15 deg)" in summary
    assert "Traceback" not in err
