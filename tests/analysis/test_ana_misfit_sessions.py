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


def _peak_ratio(data: dict, model: str) -> float:
    ms = [m for m in data["measurements"] if m["valid"]]
    y = np.array([m["normalized"] for m in ms])
    i = int(np.argmax(y))
    return float(data["fits"][model]["predicted"][i] / y[i])


def test_auto_error_model_is_the_default_and_keeps_the_true_models_statistics(tmp_path, capture_scene):
    """The default "auto" rule on held-out full-size sandpaper sessions (seeds 40-42: none of them
    looked at while choosing; the level, 1e-3, is the fitter's POOR_FIT_P, fixed beforehand). The
    true model passes the chi^2 test and keeps its measured-error fit unchanged (same chi^2, same
    interval); the wrong-shape models are rejected, get the misfit term and a fair fit (fitted over
    measured peak > 0.5, the threshold of the test above); the ranking is by the likelihood AIC and
    still picks the true model; report.json and the page say which error model and why."""
    models = "corrected-bk,lambert,oren-nayar,wolff"
    for seed in (40, 41, 42):
        session = capture_scene("sim-sandpaper.toml", tmp_path / f"s{seed}", [f"scene.seed={seed}"])
        auto = analyze_session(session, tmp_path / f"auto{seed}", models=models, html=seed == 40).data
        meas = analyze_session(session, tmp_path / f"meas{seed}", models="corrected-bk", html=False,
                               overrides=['analysis.fit.error_model="measured"']).data
        true_auto, true_meas = auto["fits"]["corrected-bk"], meas["fits"]["corrected-bk"]
        sel = true_auto["error_model"]["selection"]
        assert sel["chosen"] == "measured" and sel["p_value"] >= 1e-3 and sel["level"] == 1e-3, sel
        assert not true_auto["error_model"]["estimated"]
        assert true_auto["chi2"] == true_meas["chi2"]
        assert true_auto["params"]["slope"]["ci95"] == true_meas["params"]["slope"]["ci95"]
        for wrong in ("lambert", "oren-nayar", "wolff"):
            em = auto["fits"][wrong]["error_model"]
            assert em["selection"]["chosen"] == "misfit" and em["estimated"], (wrong, em)
            assert "rejected" in em["selection"]["reason"]
            assert _peak_ratio(auto, wrong) > 0.5, (seed, wrong, _peak_ratio(auto, wrong))
        assert auto["best_model"] == "corrected-bk"
    page = (tmp_path / "auto40" / "report.html").read_text()
    assert "error model (why)" in page and "rejected, so the misfit term is estimated" in page


def test_auto_rule_rejects_exactly_below_its_level():
    """The rule's decision against its p-value, both sides of the level, on a linear model whose
    chi^2 is set by construction (Lambert: scale only, dof = n - 1)."""
    from analysis.fitting.misfit import GOF_LEVEL, fit_with_auto_error_model
    from analysis.models import evaluate

    th = np.arange(0.0, 86.0, 5.0)
    f = evaluate("lambert", th)
    rng = np.random.default_rng(3)
    noise = rng.standard_normal(th.size)
    for factor, rejected in ((1.0, False), (30.0, True)):
        se = np.full(th.size, 0.01)
        y = f + factor * 0.01 * noise
        r = fit_with_auto_error_model("lambert", y, se, th)
        sel = r.error_model.selection
        assert sel["rejected"] is rejected and (sel["p_value"] < GOF_LEVEL) is rejected, sel
        assert r.error_model.estimated is rejected
