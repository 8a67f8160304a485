"""CSV and CUReT readers: geometry conversion, value columns, refusals with row numbers,
exclusions with reasons, sample specs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from analysis.tables import CURET_NAMES, lab_to_model_azimuth, parse_samples, read_csv_table, read_curet


def _write(tmp_path: Path, text: str, name: str = "t.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_model_geometry_radiance_and_stderr(tmp_path):
    p = _write(
        tmp_path,
        "# comment\ntheta_i,theta_r,phi_r,radiance,stderr,note\n10,20,180,0.5,0.01,a\n\n"
        "30, 0, -90, 0.25, 0.02, b\n",
    )
    t = read_csv_table(p)
    assert t.n == 2
    np.testing.assert_array_equal(t.theta_i, [10, 30])
    np.testing.assert_array_equal(t.phi_r, [180, 270])  # reduced to [0, 360)
    np.testing.assert_array_equal(t.value, [0.5, 0.25])
    np.testing.assert_array_equal(t.stderr, [0.01, 0.02])
    assert t.source["ignored_columns"] == ["note"]
    assert t.rows.tolist() == [1, 2]


def test_lab_geometry_converts_azimuth(tmp_path):
    # light and camera on the same side (same azimuth): back-scatter half, phi_r = 180
    # camera opposite the light (azimuths 180 apart): specular half, phi_r = 0
    p = _write(
        tmp_path, "THETA_I, phi_i, theta_v, phi_v, radiance\n45,0,45,0,1\n45,0,45,180,2\n30,90,10,0,3\n"
    )
    t = read_csv_table(p)
    np.testing.assert_allclose(t.phi_r, [180.0, 0.0, 90.0])
    np.testing.assert_array_equal(t.theta_r, [45, 45, 10])
    assert lab_to_model_azimuth(-10.0, 20.0) == pytest.approx(210.0)


def test_brdf_is_multiplied_by_cos_theta_i(tmp_path):
    p = _write(tmp_path, "theta_i,theta_r,phi_r,brdf,stderr\n60,0,180,0.4,0.1\n0,0,180,0.4,0.1\n")
    t = read_csv_table(p)
    np.testing.assert_allclose(t.value, [0.4 * math.cos(math.radians(60)), 0.4])
    np.testing.assert_allclose(t.stderr, [0.1 * 0.5, 0.1])
    assert "cos(theta_i)" in t.source["value"]


def test_non_positive_value_excluded_with_reason(tmp_path):
    p = _write(tmp_path, "theta_i,theta_r,phi_r,radiance\n10,10,180,0.5\n20,20,180,-0.01\n30,30,180,0\n")
    t = read_csv_table(p)
    assert t.n == 1
    assert [e.row for e in t.excluded] == [2, 3]
    assert "not positive" in t.excluded[0].reason


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        (
            "theta_i,theta_r,phi_r,radiance\n10,10,180,0.5\n95,10,180,0.5\n",
            "line 3 (data row 2): theta_i = 95",
        ),
        (
            "theta_i,theta_r,phi_r,radiance\n10,x,180,0.5\n",
            "line 2 (data row 1): theta_r = 'x' is not a number",
        ),
        ("theta_i,theta_r,phi_r,radiance\n10,10,180\n", "line 2 (data row 1): 3 fields, the header has 4"),
        ("theta_i,theta_r,phi_r,radiance,stderr\n10,10,180,1,0\n", "stderr = 0 must be positive"),
        ("theta_i,theta_r,phi_r,radiance\n10,10,nan,1\n", "phi_r = 'nan' is not finite"),
        ("theta_i,theta_r,radiance\n10,10,1\n", "no geometry"),
        ("theta_i,theta_r,phi_r\n10,10,180\n", "exactly one value column"),
        ("theta_i,theta_r,phi_r,radiance,brdf\n10,10,180,1,1\n", "exactly one value column"),
        ("theta_i,theta_r,phi_r,phi_i,theta_v,phi_v,radiance\n" + "1," * 6 + "1\n", "both geometry forms"),
        ("theta_i,theta_i,theta_r,phi_r,radiance\n1,1,1,1,1\n", "appears twice"),
        ("", "empty file"),
        ("theta_i,theta_r,phi_r,radiance\n10,10,180,-1\n", "no measurement with a positive value"),
    ],
)
def test_bad_rows_refused_with_row_and_reason(tmp_path, text, expect):
    p = _write(tmp_path, text)
    with pytest.raises(ValueError) as exc:
        read_csv_table(p)
    assert expect in str(exc.value)
    assert str(p) in str(exc.value)


def test_parse_samples():
    have = range(1, 62)
    assert parse_samples("6", have) == [6]
    assert parse_samples("6,4", have) == [6, 4]
    assert parse_samples("3-5", have) == [3, 4, 5]
    assert parse_samples("1,3-4,3", have) == [1, 3, 4]
    assert parse_samples("all", have) == list(have)
    for bad in ("0", "62", "5-3", "x", "1,,2", "4-"):
        with pytest.raises(ValueError, match="--sample"):
            parse_samples(bad, have)


def test_names_table():
    assert len(CURET_NAMES) == 61
    assert CURET_NAMES[6] == "Sandpaper" and CURET_NAMES[61] == "Moss" and CURET_NAMES[33] == "Slate_a"


def _mini_curet(tmp_path: Path, brdf: list[list[float]], overflow: list[list[float]] | None = None) -> Path:
    geo = [(1, 0.0, 0.0, 0.5, 0.0), (2, 0.3, 1.0, 0.2, 0.5), (3, 1.0, 0.0, 0.0, 0.0)]
    (tmp_path / "table.txt").write_text("".join(f"{i} {a} {b} {c} {d}\n" for i, a, b, c, d in geo))
    (tmp_path / "abrdf.dat").write_text(
        "".join(f"{k}   " + "   ".join(f"{v:.3f}" for v in row) + "\n" for k, row in enumerate(brdf, 1))
    )
    if overflow is not None:
        (tmp_path / "rover.dat").write_text(
            "".join(f"{k} " + " ".join(str(v) for v in row) + "\n" for k, row in enumerate(overflow, 1))
        )
    return tmp_path / "abrdf.dat"


def test_curet_geometry_values_and_exclusions(tmp_path):
    path = _mini_curet(tmp_path, [[0.2, -0.01, 0.3], [0.1, 0.2, 0.0]])
    t1, t2 = read_curet(path, "1-2")
    assert (t1.name, t2.name) == ("Felt", "Polyester")
    # measurement 2: theta_v = 0.3 rad, phi_v = 1.0, theta_i = 0.2, phi_i = 0.5
    assert t1.rows.tolist() == [1, 3]
    assert [(e.row, "non-positive" in e.reason) for e in t1.excluded] == [(2, True)]
    np.testing.assert_allclose(t1.theta_i, np.degrees([0.5, 0.0]))
    np.testing.assert_allclose(t1.theta_r, np.degrees([0.0, 1.0]))
    np.testing.assert_allclose(t1.value, [0.2 * math.cos(0.5), 0.3])
    assert t1.stderr is None
    assert t2.rows.tolist() == [1, 2]
    np.testing.assert_allclose(t2.phi_r[1], 180.0 + np.degrees(1.0 - 0.5))
    assert t1.source["overflow"].startswith("not checked")


def test_curet_overflow_excluded(tmp_path):
    path = _mini_curet(tmp_path, [[0.2, 0.2, 0.3]], overflow=[[0.0, 5.0, 0.5]])
    (t,) = read_curet(path, "1")
    assert t.rows.tolist() == [1, 3]
    assert t.excluded[0].row == 2 and t.excluded[0].reason.startswith("overflow: 5 %")
    assert "rover.dat" in t.source["overflow"]


def test_curet_bad_files(tmp_path):
    path = _mini_curet(tmp_path, [[0.2, 0.2]])
    with pytest.raises(ValueError, match="line 1: 2 values after the sample number"):
        read_curet(path, "1")
    (tmp_path / "table.txt").unlink()
    with pytest.raises(ValueError, match="give it with --table"):
        read_curet(path, "1")


def test_real_curet(curet_dir):
    tables = read_curet(curet_dir / "abrdf.dat", "all")
    assert len(tables) == 61
    total = sum(t.n for t in tables)
    excluded = sum(len(t.excluded) for t in tables)
    assert total + excluded == 61 * 205
    assert excluded >= 1  # sample 4 has -0.009
    s4 = tables[3]
    assert s4.name == "Rough plastic" and any("non-positive" in e.reason for e in s4.excluded)
    # README: rows 2, 11, 22, 33, 42, 49, 54, 55 lie in the plane of incidence
    s6 = tables[5]
    plane_rows = set(s6.rows[s6.in_plane()].tolist())
    assert {2, 11, 22, 33, 42, 49, 54, 55} <= plane_rows
    # rows 1-55: camera 22.5 deg from the light
    k = s6.rows <= 55
    ti, tr, pr = (np.radians(a[k]) for a in (s6.theta_i, s6.theta_r, s6.phi_r))
    # angle between light (theta_i, azimuth 180) and camera (theta_r, phi_r)
    cosang = np.cos(ti) * np.cos(tr) + np.sin(ti) * np.sin(tr) * np.cos(pr - np.pi)
    np.testing.assert_allclose(np.degrees(np.arccos(np.clip(cosang, -1, 1))), 22.5, atol=0.05)
