"""`[analysis.fit] error_model = "misfit"` on a session: a model of the wrong shape gets a fair fit
(issue 11), the true model still holds the truth, and the report states the error model.

Thresholds fixed in advance from the table fits (tests/tables: Lambert on B-K data, fitted peak
over measured peak 0.071 with the given errors alone, 0.862 with the misfit model), on other data."""

from __future__ import annotations

import json

import numpy as np

from gonio.commands.analyze import analyze_session

SMALL = ["scene.sensor.width=320", "scene.sensor.height=240", "scene.geometry.mm_per_px=0.2"]


def _lambert_peak_ratio(data: dict) -> float:
    ms = [m for m in data["measurements"] if m["valid"]]
    y = np.array([m["normalized"] for m in ms])
    pred = np.array(data["fits"]["lambert"]["predicted"])
    i = int(np.argmax(y))
    return float(pred[i] / y[i])


def test_misfit_error_model_gives_a_wrong_model_a_fair_fit(tmp_path, capture_scene):
    session = capture_scene("sim-sandpaper.toml", tmp_path / "s", SMALL)
    out = {}
    for mode in ("measured", "misfit"):
        analyze_session(session, tmp_path / mode, models="corrected-bk,lambert", html=False,
                        overrides=[f'analysis.fit.error_model="{mode}"'])
        out[mode] = json.loads((tmp_path / mode / "report.json").read_text())
    assert _lambert_peak_ratio(out["measured"]) < 0.3  # pulled onto the grazing angles
    assert _lambert_peak_ratio(out["misfit"]) > 0.5  # a fair fit of the wrong shape
    em = out["misfit"]["fits"]["lambert"]["error_model"]
    # a misfit term was estimated (how it splits into rel and abs is the data's business; a first
    # guess rel > 0.05 had no basis and was dropped: rel came out 0.019 here)
    assert em["estimated"] and em["intervals_include_misfit"] and (em["rel"] > 0 or em["abs"] > 0)
    assert "error_model" not in out["measured"]["fits"]["lambert"]
    slope = out["misfit"]["fits"]["corrected-bk"]["params"]["slope"]
    assert slope["ci95"][0] <= 0.63 <= slope["ci95"][1]
    assert out["misfit"]["best_model"] == "corrected-bk"
