"""The map-against-window agreement (analysis.report.map_section.compare) on sessions that played
no part in choosing it: its uncertainty is built from the estimators' variances (block medians,
the window fit's standard error, the simulated estimator bias and its Monte-Carlo error), so the
z-scores of held-out simulated sessions must be neither large (a tolerance too narrow) nor all
tiny (too wide). Bounds fixed before these seeds were run: every |z| <= 3.5, rms(z) >= 0.25."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gonio.cli import main

SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]
VH = ['scene.material.model="vh-rough"', "scene.material.params={slope=0.6}"]
SEEDS = (11, 12, 13, 14)


def _z(capture_scene, root, seed, extra, fit, model):
    session = capture_scene("sim-sandpaper.toml", root / f"s{seed}", [*SMALL, *extra, f"scene.seed={seed}"])
    out = root / f"a{seed}"
    assert main(["analyze", str(session), "--models", fit, "--out", str(out), "--map", model]) == 0
    comp = json.loads((out / "report.json").read_text())["map"]["comparison"]
    zs = []
    for p in ("slope", "n"):
        c = comp.get(p)
        if c:
            zs.append((c["difference"] - c["estimator_bias"]) / c["uncertainty"])
    return zs


@pytest.mark.parametrize(
    ("extra", "fit", "model"),
    [(VH, "vh-rough", "vh-rough"), ([], "fresnel-rough", "corrected-bk")],
    ids=["vh-rough", "corrected-bk-n-free"],
)
def test_agreement_tolerance_on_held_out_seeds(capture_scene, tmp_path, extra, fit, model):
    z = np.array([v for seed in SEEDS for v in _z(capture_scene, tmp_path, seed, extra, fit, model)])
    assert np.all(np.abs(z) <= 3.5), z
    assert np.sqrt(np.mean(z**2)) >= 0.25, z
