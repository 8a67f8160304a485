"""`gonio fit`: CSV and CUReT tables end to end (report.json schema, report.html sections),
bad input refused with exit 2 and one line naming the file and reason."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from analysis.models import evaluate
from analysis.report import SCHEMA_VERSION
from gonio.cli import main


def synthetic_csv(
    path: Path, model: str = "lambert+vh-rough", seed: int = 0, lab: bool = False, **truth
) -> Path:
    """A bidirectional table of `model` with 3 % + floor noise and no stderr column."""
    truth = truth or {"diffuse_fraction": 0.6, "slope": 0.3}
    rng = np.random.default_rng(seed)
    rows = []
    for ti in (0.0, 20.0, 40.0, 60.0, 75.0):
        for tr in (0.0, 15.0, 30.0, 45.0, 60.0, 75.0):
            for pr in (0.0, 60.0, 120.0, 180.0):
                f = float(evaluate(model, ti, tr, pr, **truth))
                y = f * (1 + 0.03 * rng.standard_normal()) + 0.002 * rng.standard_normal()
                if lab:  # light at azimuth 30, camera at phi_v = phi_r - 180 + 30
                    rows.append(f"{ti},30,{tr},{pr - 180 + 30},{y / math.cos(math.radians(ti))}")
                else:
                    rows.append(f"{ti},{tr},{pr},{y}")
    head = "theta_i,phi_i,theta_v,phi_v,brdf" if lab else "theta_i,theta_r,phi_r,radiance"
    path.write_text(head + "\n" + "\n".join(rows) + "\n")
    return path


def test_csv_end_to_end(tmp_path, capsys):
    table = synthetic_csv(tmp_path / "lab.csv")
    out = tmp_path / "out"
    assert main(["fit", str(table), "--models", "lambert,lambert+vh-rough", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "best model (AIC): lambert+vh-rough" in printed
    data = json.loads((out / "report.json").read_text())
    assert data["schema"] == SCHEMA_VERSION
    ms = [m for m in data["measurements"] if m["valid"]]
    assert ms and all({"theta_i_deg", "theta_r_deg", "phi_r_deg", "value", "row"} <= set(m) for m in ms)
    assert data["best_model"] == "lambert+vh-rough"
    fit = data["fits"]["lambert+vh-rough"]
    assert fit["error_model"]["estimated"] and not fit["error_model"]["stderr_given"]
    assert 0.01 < fit["error_model"]["rel"] < 0.1
    d = fit["params"]["diffuse_fraction"]
    assert d["ci95"][0] <= 0.6 <= d["ci95"][1]
    assert set(data["error_model"]) == {"lambert", "lambert+vh-rough"}
    page = (out / "report.html").read_text()
    for section in (
        "Bidirectional measurements",
        "In the plane of incidence",
        "Measured against predicted",
        "Residuals against θi and θr",
        "Ranking",
        "Error model",
    ):
        assert section in page
    assert "NaN" not in (out / "report.json").read_text()


def test_lab_geometry_gives_the_same_fit(tmp_path):
    a = synthetic_csv(tmp_path / "a.csv")
    b = synthetic_csv(tmp_path / "b.csv", lab=True)
    for p in (a, b):
        assert (
            main(
                ["fit", str(p), "--models", "lambert+vh-rough", "--out", str(tmp_path / p.stem), "--no-html"]
            )
            == 0
        )
    fa, fb = (
        json.loads((tmp_path / s / "report.json").read_text())["fits"]["lambert+vh-rough"] for s in "ab"
    )
    assert fb["params"]["slope"]["value"] == pytest.approx(fa["params"]["slope"]["value"], rel=1e-6)


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["--models", "lamberd"], "did you mean 'lambert'"),
        (["--sample", "3"], "--sample and --table apply to --format curet only"),
        (["--error-model", "given"], "needs a stderr column"),
        (["--error-model", "auto"], "--error-model auto needs a stderr column"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, capsys, args, expect):
    table = synthetic_csv(tmp_path / "t.csv")
    assert main(["fit", str(table), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert expect in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "report.json").exists()


def test_bad_table_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("theta_i,theta_r,phi_r,radiance\n10,10,180,1\n10,100,180,1\n")
    assert main(["fit", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "line 3 (data row 2): theta_r = 100" in err
    assert main(["fit", str(tmp_path / "missing.csv")]) == 2
    assert main(["fit", str(tmp_path / "t.txt")]) == 2


def test_curet_one_sample(curet_dir, tmp_path, capsys):
    out = tmp_path / "s4"
    code = main(
        [
            "fit",
            str(curet_dir / "abrdf.dat"),
            "--sample",
            "4",
            "--models",
            "lambert,oren-nayar",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    data = json.loads((out / "report.json").read_text())
    assert data["source"]["name"] == "Rough plastic" and data["source"]["sample"] == 4
    bad = [m for m in data["measurements"] if not m["valid"]]
    assert bad and all("non-positive" in m["reason"] for m in bad)
    assert len(data["measurements"]) == 205
    assert any("saturation not checked" in w for w in data["warnings"])
    plane = [m for m in data["measurements"] if m.get("in_plane")]
    assert len(plane) >= 8


def test_curet_needs_a_sample(curet_dir, capsys):
    assert main(["fit", str(curet_dir / "abrdf.dat")]) == 2
    assert "--sample" in capsys.readouterr().err


def test_session_reports_get_the_section_only_when_bidirectional(tmp_path, capture_scene_for_batch):
    bistatic = capture_scene_for_batch(
        "sim-sandpaper.toml", tmp_path / "b", ['geometry.rig="bistatic"', "geometry.camera_angle_deg=22.5"]
    )
    colocated = capture_scene_for_batch("sim-sandpaper.toml", tmp_path / "c", [])
    for session, shown in ((bistatic, True), (colocated, False)):
        assert (
            main(["analyze", str(session), "--models", "corrected-bk,lambert", "--out", str(session / "r")])
            == 0
        )
        data = json.loads((session / "r" / "report.json").read_text())
        page = (session / "r" / "report.html").read_text()
        assert (data["bidirectional"] is not None) is shown
        assert ("Measured against predicted, every geometry" in page) is shown
        if shown:
            ms = data["bidirectional"]["measurements"]
            assert ms and all(
                abs(m["theta_i_deg"] - m["theta_r_deg"]) > 1.0 or m["theta_i_deg"] < 12 for m in ms
            )


def _overflow_file(path, samples, hot):
    """CUReT's overflow layout (as abrdf.dat: the sample number, then 205 percentages), all 0.5 %
    except `hot` = {(sample, measurement): percent}."""
    lines = []
    for s in samples:
        vals = [hot.get((s, k), 0.5) for k in range(1, 206)]
        lines.append(f"{s}   " + "   ".join(f"{v:.3f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")


def test_curet_overflow_files_exclude_saturated_entries(curet_dir, tmp_path, capsys):
    """The overflow path end to end on the real abrdf.dat with synthetic overflow files in tmp (the
    shared copy has none; nothing is written beside the data): rover/gover/bover.dat beside a copy
    of abrdf.dat are found, the largest channel decides, entries above the 1 % limit are excluded
    with their percentage, the rest are fitted, and the report names the files instead of warning
    that saturation was not checked. A malformed overflow file is refused naming file and line."""
    import shutil

    data = tmp_path / "curet"
    data.mkdir()
    for name in ("abrdf.dat", "table.txt"):
        shutil.copy(curet_dir / name, data / name)
    samples = range(1, 62)
    # sample 6 (Sandpaper): measurement 7 hot in red, 50 in green, 120 in blue, 121 exactly at the limit
    _overflow_file(data / "rover.dat", samples, {(6, 7): 12.5, (6, 121): 1.0})
    _overflow_file(data / "gover.dat", samples, {(6, 50): 3.0})
    _overflow_file(data / "bover.dat", samples, {(6, 120): 1.01})
    out = tmp_path / "s6"
    args = ["fit", str(data / "abrdf.dat"), "--sample", "6", "--models", "lambert", "--out", str(out)]
    assert main(args) == 0
    rep = json.loads((out / "report.json").read_text())
    bad = {m["row"]: m["reason"] for m in rep["measurements"] if not m["valid"]}
    assert sorted(bad) == [7, 50, 120], bad
    assert bad[7].startswith("overflow: 12.5 %") and bad[50].startswith("overflow: 3 %")
    assert bad[120].startswith("overflow: 1.01 %") and "limit 1 %" in bad[120]
    assert rep["source"]["fitted"] == 205 - 3 and rep["source"]["excluded"] == 3
    assert all(f in rep["source"]["overflow"] for f in ("rover.dat", "gover.dat", "bover.dat"))
    assert not any("saturation not checked" in w for w in rep["warnings"])
    page = (out / "report.html").read_text()
    assert "overflow: 12.5 %" in page
    # another sample of the same files: nothing above the limit, nothing excluded
    assert main(["fit", str(data / "abrdf.dat"), "--sample", "5", "--models", "lambert", "--out",
                 str(tmp_path / "s5"), "--no-html"]) == 0
    assert json.loads((tmp_path / "s5" / "report.json").read_text())["source"]["excluded"] == 0
    # a malformed overflow file: one line naming the file and the line, exit 2, nothing written
    text = (data / "gover.dat").read_text().splitlines()
    text[2] = text[2].replace("0.500", "n/a", 1)
    (data / "gover.dat").write_text("\n".join(text) + "\n")
    capsys.readouterr()
    assert main(["fit", str(data / "abrdf.dat"), "--sample", "6", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gover.dat: line 3: 'n/a' is not a number" in err[0], err
    assert not (tmp_path / "bad").exists()


def test_auto_error_model_for_a_table_with_stderr(tmp_path):
    """`--error-model auto` on a CSV whose stderr column is the true noise: the true model passes
    the chi^2 test and keeps the given errors, Lambert is rejected and gets the misfit term, the
    likelihood AIC ranks the true model first; each fit says which and why."""
    truth = {"diffuse_fraction": 0.6, "slope": 0.3}
    rng = np.random.default_rng(21)
    rows = []
    for ti in (0.0, 20.0, 40.0, 60.0, 75.0):
        for tr in (0.0, 15.0, 30.0, 45.0, 60.0, 75.0):
            for pr in (0.0, 60.0, 120.0, 180.0):
                f = float(evaluate("lambert+vh-rough", ti, tr, pr, **truth))
                se = 0.03 * f + 0.002
                rows.append(f"{ti},{tr},{pr},{f + se * rng.standard_normal()},{se}")
    table = tmp_path / "t.csv"
    table.write_text("theta_i,theta_r,phi_r,radiance,stderr\n" + "\n".join(rows) + "\n")
    out = tmp_path / "o"
    args = ["fit", str(table), "--models", "lambert,lambert+vh-rough", "--error-model", "auto",
            "--out", str(out)]
    assert main(args) == 0
    data = json.loads((out / "report.json").read_text())
    true, wrong = data["fits"]["lambert+vh-rough"]["error_model"], data["fits"]["lambert"]["error_model"]
    assert true["selection"]["chosen"] == "measured" and not true["estimated"] and true["stderr_given"]
    assert wrong["selection"]["chosen"] == "misfit" and wrong["estimated"]
    assert wrong["selection"]["p_value"] < 1e-3 <= true["selection"]["p_value"]
    assert data["best_model"] == "lambert+vh-rough"
    assert "the model describes the data within their errors" in (out / "report.html").read_text()
