"""Registry contents, check_params/evaluate validation messages, broadcasting, and `gonio model`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis.models import ALIASES, REGISTRY, check_params, evaluate, resolve
from gonio.cli import main

EXPECTED = {
    "lambert", "oren-nayar", "wolff", "wolff-nayar-oren",
    *(f"{f}-{form}" for f in ("bk", "vh", "fresnel") for form in ("series", "series-exp", "slight", "rough")),
    "lambert+vh-rough", "oren-nayar+vh-rough",
}


def test_registry_lists_every_model_with_units_and_bounds() -> None:
    assert set(REGISTRY) == EXPECTED
    assert ALIASES == {"corrected-bk": "fresnel-rough"}
    assert resolve("corrected-bk") is REGISTRY["fresnel-rough"]
    for spec in REGISTRY.values():
        assert spec.description and spec.equation and 0 < spec.error_bound <= 1e-12
        for p in spec.params:
            assert p.lower <= p.default <= p.upper and p.description
    units = {p.name: p.unit for s in REGISTRY.values() for p in s.params}
    assert units == {"sigma_alpha": "deg", "n": "", "sigma": "um", "T": "um", "wavelength": "um", "slope": "",
                     "diffuse_fraction": ""}
    assert REGISTRY["fresnel-series"].param_names == ("sigma", "T", "wavelength", "n")
    assert REGISTRY["vh-rough"].param_names == ("slope",)


@pytest.mark.parametrize(
    ("name", "params", "match"),
    [
        ("bk-rogh", {}, r"unknown model 'bk-rogh' \(did you mean 'bk-rough'\?\)"),
        ("vh-rough", {"sigma": 1.0}, r"model 'vh-rough' has no parameter 'sigma'.*parameters: slope"),
        ("vh-series", {"sigma": -1.0}, r"parameter sigma must be in \[0, 10000\] um"),
        ("vh-series", {"T": -0.5}, r"parameter T must be in \[0, 100000\] um"),
        ("wolff", {"n": 0.9}, r"parameter n must be in \[1, 10\]"),
        ("oren-nayar", {"sigma_alpha": 91.0}, r"sigma_alpha must be in \[0, 90\] deg"),
        ("vh-rough", {"slope": float("nan")}, r"slope must be in"),
        ("corrected-bk", {"n": np.array([1.5, 0.5])}, r"model 'fresnel-rough': parameter n"),
    ],
)
def test_check_params_messages(name, params, match) -> None:
    with pytest.raises(ValueError, match=match):
        check_params(name, params)
    with pytest.raises(ValueError, match=match):
        evaluate(name, 10.0, **params)


@pytest.mark.parametrize("kw", [{"theta_i": -1.0}, {"theta_i": 90.5}, {"theta_i": 10.0, "theta_r": 91.0},
                                {"theta_i": 10.0, "theta_r": 10.0, "phi_r": np.inf}])
def test_angles_outside_range_are_rejected(kw) -> None:
    with pytest.raises(ValueError, match=r"theta_i|theta_r|phi_r"):
        evaluate("lambert", **kw)


def test_check_params_accepts_valid_and_defaults() -> None:
    check_params("fresnel-rough", {"slope": 0.63, "n": 1.5})
    check_params("lambert", {})
    assert float(evaluate("vh-rough", 20.0)) == float(evaluate("vh-rough", 20.0, slope=0.3))


def test_broadcasting_over_angles_and_parameters() -> None:
    th = np.arange(0, 91, 5.0)
    out = evaluate("fresnel-series", th, sigma=np.array([[0.01], [0.1], [1.0]]), n=1.5)
    assert out.shape == (3, 19)
    assert np.array_equal(out[1], evaluate("fresnel-series", th, sigma=0.1, n=1.5))
    assert evaluate("lambert", th, np.zeros((2, 1)), 180.0).shape == (2, 19)
    assert evaluate("wolff", 30.0, n=1.5).shape == ()


def test_camera_on_normal_geometry() -> None:
    th = np.arange(0, 90, 10.0)
    assert np.allclose(evaluate("wolff", th, 0.0, 0.0, n=1.0), np.cos(np.deg2rad(th)), rtol=1e-15)


def test_cli_json(capsys) -> None:
    assert main(["model", "vh-rough", "--theta-i", "0:90:5", "--param", "slope=0.6", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"model", "params", "theta_i", "theta_r", "phi_r", "radiance"}
    assert obj["model"] == "vh-rough" and obj["params"] == {"slope": 0.6}
    assert len(obj["theta_i"]) == len(obj["theta_r"]) == len(obj["phi_r"]) == len(obj["radiance"]) == 19
    assert obj["theta_i"][-1] == 90.0 and obj["radiance"][-1] == 0.0
    assert np.allclose(obj["radiance"], evaluate("vh-rough", np.arange(0, 91, 5.0), slope=0.6), rtol=1e-15)


def test_cli_grid_table_and_divergence(capsys) -> None:
    rc = main(["model", "bk-series", "--theta-i", "0,90", "--theta-r", "0:20:10", "--phi-r", "180",
               "--param", "sigma=0.05", "T=2"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 + 6 and "inf" in lines[-1]
    assert main(["model", "bk-series", "--theta-i", "90", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["radiance"] == [None]


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["model", "wolf"], "did you mean 'wolff'"),
        (["model", "vh-rough", "--param", "slop=1"], "no parameter 'slop'"),
        (["model", "vh-rough", "--param", "slope=-1"], r"slope must be in"),
        (["model", "vh-rough", "--param", "slope"], "expected key=value"),
        (["model", "lambert", "--theta-i", "0:100:10"], r"theta_i must be in \[0, 90\]"),
        (["model", "lambert", "--theta-i", "0:90:0"], "start:stop:step"),
    ],
)
def test_cli_errors_exit_2_with_one_line(capsys, argv, match) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gonio model: ")
    assert __import__("re").search(match, err)
