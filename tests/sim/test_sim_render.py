"""Renderer: frame geometry against W cos(theta), radiance against the model, coverage, 90 deg."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.models import RigGeometry
from sim.config import SceneConfig
from sim.render import Renderer, render, render_radiance, sample_bbox_px, true_slope_map

E = 1.0e5
BG = 40.0


def scene(**over: object) -> SceneConfig:
    data: dict = {
        "sample": {"width_mm": 30.0, "height_mm": 20.0, "albedo": 0.8},
        "material": {"model": "lambert", "params": {}},
        "texture": {"kind": "none"},
        "geometry": {"mm_per_px": 0.1},
        "sensor": {"width": 400, "height": 300},
        "light": {"electrons_per_s": E, "background_e_per_s": BG},
    }
    for key, value in over.items():
        node = data
        parts = key.split("__")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return SceneConfig.model_validate(data)


def fresnel(theta_deg: np.ndarray, n: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance (models.md eq. 10), written independently, with its limit at 0."""
    t = np.radians(np.asarray(theta_deg, dtype=float))
    f0 = ((n - 1) / (n + 1)) ** 2
    safe = np.where(t == 0, 0.5, t)
    tt = np.arcsin(np.sin(safe) / n)
    f = (
        0.5
        * (np.sin(safe - tt) ** 2 / np.sin(safe + tt) ** 2)
        * (1 + np.cos(safe + tt) ** 2 / np.cos(safe - tt) ** 2)
    )
    return np.where(t == 0, f0, f)


def sample_width_px(frame: np.ndarray, row: int, sample_value: float) -> float:
    """Coverage-weighted width of the sample in one row (pixels)."""
    return float(np.sum((frame[row].astype(float) - BG) / (sample_value - BG)))


@pytest.mark.parametrize("theta", [0.0, 5.0, 17.5, 30.0, 45.0, 60.0, 75.0, 85.0, 89.0])
def test_projected_width_is_w_cos_theta(theta):
    sc = scene()
    frame = render_radiance(sc, theta)
    value = E * 0.8 * math.cos(math.radians(theta))
    width = sample_width_px(frame, 150, value)
    assert width == pytest.approx(30.0 / 0.1 * math.cos(math.radians(theta)), rel=1e-5, abs=1e-4)
    bbox = sample_bbox_px(sc, theta)
    assert bbox is not None
    assert bbox[1] - bbox[0] == pytest.approx(300.0 * math.cos(math.radians(theta)), rel=1e-12)
    assert bbox[3] - bbox[2] == pytest.approx(200.0)


@settings(max_examples=40, deadline=None)
@given(
    theta=st.floats(0.0, 89.5),
    width=st.floats(1.0, 60.0),
    mm_per_px=st.floats(0.05, 0.5),
    w=st.integers(50, 301),
)
def test_coverage_is_exact_for_any_geometry(theta, width, mm_per_px, w):
    sc = scene(sample__width_mm=width, geometry__mm_per_px=mm_per_px, sensor__width=w, sensor__height=81)
    frame = render_radiance(sc, theta)
    assert np.all(np.isfinite(frame))
    value = E * 0.8 * math.cos(math.radians(theta))
    lo, hi = min(value, BG), max(value, BG)
    assert frame.min() >= lo * (1 - 1e-6) - 1e-3 and frame.max() <= hi * (1 + 1e-6) + 1e-3
    visible = min(width * math.cos(math.radians(theta)) / mm_per_px, float(w))
    if value - BG > 1.0:
        assert sample_width_px(frame, 40, value) == pytest.approx(visible, rel=2e-5, abs=2e-3)


def test_partial_rows_get_their_coverage():
    sc = scene(sample__height_mm=20.05)  # 200.5 px tall: a quarter row at top and bottom
    frame = render_radiance(sc, 0.0)
    value = E * 0.8
    column = (frame[:, 200].astype(float) - BG) / (value - BG)
    assert column.sum() == pytest.approx(200.5, rel=1e-6)
    assert sorted(np.round(column[(column > 1e-6) & (column < 1 - 1e-6)], 6)) == [0.25, 0.25]


def test_ninety_degrees_shows_background_only():
    sc = scene()
    for theta in (90.0, 90.3, -90.0, 120.0):
        frame = render_radiance(sc, theta)
        assert frame.shape == (300, 400)
        assert np.all(frame == np.float32(BG))
        assert sample_bbox_px(sc, theta) is None
    assert render(sc, 90.0).patch is None


@pytest.mark.parametrize("theta", [0.0, 10.0, 30.0, 50.0, 70.0, 80.0])
def test_window_mean_follows_the_fresnel_rough_model(theta):
    m, n = 0.63, 1.5
    sc = scene(material__model="fresnel-rough", material__params={"slope": m, "n": n})
    frame = render_radiance(sc, theta)
    x0, x1, y0, y1 = sample_bbox_px(sc, theta)
    win = frame[int(y0) + 5 : int(y1) - 5, int(math.ceil(x0)) + 1 : int(x1) - 1]
    t = math.radians(theta)
    expected = (1 - fresnel(theta, n)) ** 2 * math.exp(-(math.tan(t) ** 2) / (4 * m * m))
    expected /= (1 - fresnel(0.0, n)) ** 2
    assert win.size > 0
    assert float(win.mean()) / (E * 0.8) == pytest.approx(float(expected), rel=2e-6, abs=1e-9)


def test_white_lambertian_at_zero_gives_the_light_level():
    sc = scene(sample__albedo=1.0)
    frame = render_radiance(sc, 0.0)
    assert float(frame[150, 200]) == pytest.approx(E, rel=1e-7)


@pytest.mark.parametrize("kind", ["sandpaper", "wallpaper"])
@pytest.mark.parametrize("theta", [0.0, 40.0, 80.0])
def test_texture_flux_is_conserved_and_attached_to_the_sample(kind, theta):
    """Exact box filtering: the sample's total flux in a row is c * sum of its texels at any angle."""
    sc = scene(
        texture__kind=kind, texture__contrast=0.3, texture__scale_mm=0.4 if kind == "sandpaper" else 5.0
    )
    r = Renderer(sc)
    rad = r.radiance(theta)
    c = math.cos(math.radians(theta))
    f = c  # lambert
    x0, x1, _, _ = r.bbox_px(theta)
    j0 = rad.x0
    cols = np.arange(j0, j0 + rad.patch.shape[1], dtype=float)
    colcov = np.clip(np.minimum(cols + 1, x1) - np.maximum(cols, x0), 0, 1)
    row = 150 - rad.y0
    sample_part = rad.patch[row].astype(float) - BG * (1 - colcov)
    expected = c * f * r.base[row].sum()
    assert sample_part.sum() == pytest.approx(expected, rel=3e-6)
    tex = r.base / (E * 0.8)
    assert tex.mean() == pytest.approx(1.0, rel=1e-9)
    assert 0.1 < tex.std() < 0.45
    assert tex.min() > 0


def test_supersampling_converges_to_the_analytic_edges():
    sc = scene(sample__width_mm=30.03)
    theta = 37.0
    exact = render(sc, theta, antialias="analytic").to_array().astype(float)
    errors = []
    for n in (1, 4, 16, 64):
        approx = render(sc, theta, antialias="supersample", supersampling=n).to_array().astype(float)
        errors.append(np.abs(approx - exact).max() / (E * 0.8))
    assert errors[-1] < 0.02
    assert errors[0] > errors[-1]
    assert all(b <= a + 1e-12 for a, b in zip(errors, errors[1:], strict=False))


def test_bistatic_geometry_uses_theta_minus_alpha():
    alpha = 20.0
    sc, rig = scene(), RigGeometry("bistatic", alpha)
    theta = 50.0
    frame = render_radiance(sc, theta, rig=rig)
    # Lambert depends on theta_i only; the width on theta - alpha
    value = E * 0.8 * math.cos(math.radians(theta))
    width = sample_width_px(frame, 150, value)
    assert width == pytest.approx(300.0 * math.cos(math.radians(theta - alpha)), rel=1e-5)
    # light and camera on opposite sides of the normal at theta = 10 < alpha: forward scatter
    g = render(sc, 10.0, rig=rig).geometry
    assert (g.theta_i, g.theta_r, g.phi_r) == (10.0, 10.0, 0.0)
    g = render(sc, 50.0, rig=rig).geometry
    assert (g.theta_i, g.theta_r, g.phi_r) == (50.0, 30.0, 180.0)


def test_camera_on_the_normal_sees_the_full_width():
    sc = scene(material__model="oren-nayar", material__params={"sigma_alpha": 20.0})
    rad = render(sc, 60.0, rig=RigGeometry("normal"))
    assert rad.geometry.theta_r == 0.0 and rad.geometry.theta_i == 60.0
    frame = rad.to_array()
    centre = float(frame[150, 200])
    width = sample_width_px(frame, 150, centre)
    assert width == pytest.approx(300.0, rel=1e-5)


def test_pinhole_far_away_matches_orthographic_and_angles_vary_per_pixel():
    ortho = scene(material__model="fresnel-rough", material__params={"slope": 0.5, "n": 1.5})
    far = scene(
        material__model="fresnel-rough",
        material__params={"slope": 0.5, "n": 1.5},
        geometry__projection="pinhole",
        geometry__distance_mm=1.0e6,
    )
    a = render_radiance(ortho, 40.0).astype(float)
    b = render_radiance(far, 40.0).astype(float)
    assert np.abs(a - b).max() / (E * 0.8) < 1e-3
    near = scene(
        material__model="fresnel-rough",
        material__params={"slope": 0.5, "n": 1.5},
        geometry__projection="pinhole",
        geometry__distance_mm=150.0,
    )
    bbox = sample_bbox_px(near, 40.0)
    t, D, f = math.radians(40.0), 150.0, 1500.0
    c, s = math.cos(t), math.sin(t)
    assert bbox[0] == pytest.approx(200 + f * c * (-15.0) / (D - 15.0 * s))
    assert bbox[1] == pytest.approx(200 + f * c * 15.0 / (D + 15.0 * s))
    assert np.all(np.isfinite(render_radiance(near, 40.0)))


def test_pinhole_pixels_follow_the_model_at_their_own_angles():
    """Per-pixel (theta_r, phi_r) from an independent ray-plane construction in the lab frame."""
    from analysis.models import evaluate

    theta, D, p = 35.0, 120.0, 0.1
    params = {"sigma_alpha": 30.0}
    sc = scene(
        material__model="oren-nayar",
        material__params=params,
        geometry__projection="pinhole",
        geometry__distance_mm=D,
    )
    frame = render_radiance(sc, theta).astype(float)
    f = D / p
    t = math.radians(theta)
    normal = np.array([math.sin(t), 0.0, math.cos(t)])
    light = np.array([0.0, 0.0, 1.0])
    centre = np.array([0.0, 0.0, D])
    x0, x1, y0, y1 = sample_bbox_px(sc, theta)
    for row in (100, 150, 190):
        for col in np.linspace(x0 + 3, x1 - 3, 7).astype(int):
            d = np.array([col + 0.5 - 200.0, row + 0.5 - 150.0, -f])
            hit = centre - (normal @ centre) / (normal @ d) * d
            view = (centre - hit) / np.linalg.norm(centre - hit)
            theta_r = math.degrees(math.acos(normal @ view))
            lt, vt = light - (normal @ light) * normal, view - (normal @ view) * normal
            cos_between = float(lt @ vt / (np.linalg.norm(lt) * np.linalg.norm(vt)))
            phi_r = 180.0 - math.degrees(math.acos(max(-1.0, min(1.0, cos_between))))
            value = evaluate("oren-nayar", theta, theta_r, phi_r, **params) / evaluate(
                "oren-nayar", 0.0, **params
            )
            assert frame[row, col] / (E * 0.8) == pytest.approx(float(value), rel=2e-5)


def test_slope_map_gradient_and_patches():
    base = {"material__model": "fresnel-rough", "material__params": {"slope": 0.5, "n": 1.5}}
    grad = scene(**base, texture__slope_map="gradient", texture__slope_map_amplitude=0.4)
    m = true_slope_map(grad, (4, 10))
    assert m[0, 0] == pytest.approx(0.5 * (1 - 0.4 * 0.9))
    assert m[0, -1] == pytest.approx(0.5 * (1 + 0.4 * 0.9))
    assert np.all(np.diff(m, axis=1) > 0) and np.all(m == m[0])
    frame = render_radiance(grad, 60.0)
    x0, x1, _, _ = sample_bbox_px(grad, 60.0)
    row = frame[150, int(math.ceil(x0)) + 1 : int(x1) - 1].astype(float)
    assert row[-1] > 2 * row[0]  # rougher on the right: slower fall-off, brighter at 60 deg
    at0 = render_radiance(grad, 0.0)[150, 60:340]
    assert np.ptp(at0) < 1e-3 * at0.mean()  # normalised per slope: uniform at 0 deg
    patches = scene(**base, texture__slope_map="patches", texture__slope_map_amplitude=0.5)
    pm = true_slope_map(patches, (40, 40))
    assert len(np.unique(np.round(pm, 12))) == 16
    assert np.all((pm >= 0.25 - 1e-12) & (pm <= 0.75 + 1e-12))
    r = Renderer(patches)
    assert len(r.mult_values) == 16  # one model evaluation per distinct slope
    # each patch's brightness at 50 deg follows the model at the patch's own slope
    frame = render_radiance(patches, 50.0)
    x0, x1, y0, y1 = sample_bbox_px(patches, 50.0)
    cx = x0 + (x1 - x0) * (0.5 + 1) / 4  # centre of patch column 1
    cy = y0 + (y1 - y0) * (0.5 + 2) / 4  # centre of patch row 2
    slope = true_slope_map(patches, (4, 4))[2, 1]
    t = math.radians(50.0)
    expected = (
        (1 - fresnel(50.0, 1.5)) ** 2
        / (1 - fresnel(0.0, 1.5)) ** 2
        * math.exp(-(math.tan(t) ** 2) / (4 * slope**2))
    )
    assert float(frame[int(cy), int(cx)]) / (E * 0.8) == pytest.approx(float(expected), rel=1e-5)


def test_slope_map_needs_a_material_with_a_slope():
    with pytest.raises(ValueError, match="slope"):
        Renderer(scene(texture__slope_map="gradient", texture__slope_map_amplitude=0.3))


@pytest.mark.parametrize("projection", ["orthographic", "pinhole"])
@pytest.mark.parametrize("rig", ["colocated", "bistatic", "normal"])
@pytest.mark.parametrize("slope_map", ["none", "gradient", "patches"])
def test_every_option_combination_gives_finite_frames(projection, rig, slope_map):
    sc = scene(
        material__model="fresnel-rough",
        material__params={"slope": 0.5, "n": 1.5},
        texture__kind="sandpaper",
        texture__slope_map=slope_map,
        texture__slope_map_amplitude=0.3 if slope_map != "none" else 0.0,
        geometry__projection=projection,
        geometry__distance_mm=200.0,
        sensor__width=160,
        sensor__height=120,
        sample__width_mm=10.0,
        sample__height_mm=8.0,
    )
    geo = RigGeometry(rig, 25.0 if rig == "bistatic" else 0.0)
    for theta in (0.0, 12.5, 45.0, 70.0, 89.9):
        frame = render_radiance(sc, theta, rig=geo)
        assert frame.shape == (120, 160) and np.all(np.isfinite(frame)) and frame.min() >= 0.0
    at90 = render_radiance(sc, 90.0, rig=geo)  # grazing light: nothing is lit
    if rig == "colocated":
        assert np.all(at90 == np.float32(BG))  # and nothing is seen
    else:
        assert at90.min() == 0.0 and at90.max() == np.float32(BG)  # a dark sample on the background


@pytest.mark.parametrize("theta", [10.0, 20.0, 50.0])
def test_bistatic_radiance_uses_theta_r_and_phi_r(theta):
    from analysis.models import evaluate

    params = {"sigma_alpha": 25.0}
    sc = scene(
        material__model="oren-nayar",
        material__params=params,
    )
    rig = RigGeometry("bistatic", 20.0)
    frame = render_radiance(sc, theta, rig=rig)
    x0, x1, y0, y1 = sample_bbox_px(sc, theta, rig)
    win = frame[int(y0) + 3 : int(y1) - 3, int(math.ceil(x0)) + 1 : int(x1) - 1].astype(float)
    theta_r = abs(theta - 20.0)
    phi_r = 180.0 if theta >= 20.0 else 0.0  # light and camera on one side of the normal, or not
    expected = evaluate("oren-nayar", theta, theta_r, phi_r, **params) / evaluate("oren-nayar", 0.0, **params)
    assert win.mean() / (E * 0.8) == pytest.approx(float(expected), rel=1e-6)
    if theta < 20.0:  # forward scatter: no back-scatter term of Oren-Nayar
        colocated = evaluate("oren-nayar", theta, **params) / evaluate("oren-nayar", 0.0, **params)
        assert win.mean() / (E * 0.8) < float(colocated)
