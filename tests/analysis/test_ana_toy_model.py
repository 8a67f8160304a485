"""Adding a model is one registration: a toy model registered in one place gets fits with
intervals, report rows and its own regime warnings through the whole analysis."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis.config import AnalysisConfig
from analysis.fitting import fit_models
from analysis.models import ModelKnowledge, ModelSpec, ParamSpec, Validity, evaluate, register, unregister
from analysis.pipeline import analyze
from analysis.report import write_report

POWER = ParamSpec("power", "", 0.1, 50.0, 1.0, "exponent p of the cosine lobe", (0.5, 2.0, 5.0, 15.0))


def _lobe(geo, power):
    """cos(theta_i)^p (a toy model)."""
    return geo.ci**power


def _valid(params, cos_i, cos_r):
    p = params["power"]
    return None if p <= 10.0 else f"toy lobe with power {p:.3g} > 10: too sharp for this toy"


@pytest.fixture()
def toy():
    spec = register(
        ModelSpec(
            "toy-lobe",
            "cos^p lobe (test)",
            "none",
            (POWER,),
            _lobe,
            aliases=("toy",),
            knowledge=ModelKnowledge(validity=Validity(("power",), _valid)),
        )
    )
    yield spec
    unregister("toy-lobe")


ANGLES = np.arange(0.0, 86.0, 5.0)


def _data(power, seed):
    f = evaluate("toy-lobe", ANGLES, power=power)
    rng = np.random.default_rng(seed)
    sd = 0.003 + 0.02 * f
    y = f + rng.normal(0.0, sd)
    return y / y[0], sd / y[0]


def test_toy_model_fits_with_an_interval_and_its_regime_warning(toy):
    y, se = _data(3.0, 1)
    fits = fit_models(["toy", "lambert"], y, se, ANGLES)
    p = fits["toy"].params["power"]
    assert fits["toy"].canonical == "toy-lobe" and p.ci95[0] <= 3.0 <= p.ci95[1]
    assert not any("too sharp" in w for w in fits["toy"].warnings)
    y, se = _data(14.0, 2)
    fits = fit_models(["toy"], y, se, ANGLES)
    assert any("too sharp for this toy" in w for w in fits["toy"].warnings)


def test_toy_model_through_the_pipeline_and_report(toy, tmp_path, synth):
    recs = synth.make_session(tmp_path / "s", lambda t: 0.5 * evaluate("toy-lobe", t, power=2.5), seed=3)
    cfg = AnalysisConfig.model_validate(
        {"models": ["toy-lobe", "lambert"], "window": {"margin_px": 3, "min_pixels": 40}}
    )
    result = analyze(recs, cfg, {"id": "toy"}, {"model": "toy-lobe", "params": {"power": 2.5}})
    rep = write_report(result, tmp_path / "r", html=False)
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    row = data["fits"]["toy-lobe"]["params"]["power"]
    assert row["ci95"][0] <= 2.5 <= row["ci95"][1]
    assert data["ground_truth"]["comparison"]["toy-lobe"]["power"]["within_ci95"] is True
    assert rep.best_model == "toy-lobe"
