"""analysis.radiometry on plain data: HDR merge, flat field, response file, white reference."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from analysis.frames import LinearFrame, linearise_pixels
from analysis.radiometry.flat import apply_flat, make_flat, read_flat, window_correction, write_flat
from analysis.radiometry.hdr import brackets, is_bracketed, merge_visit
from analysis.radiometry.response import ResponseCurve, read_response, write_response
from analysis.radiometry.white import reflectance_factors, white_radiance


def _frame(radiance: np.ndarray, t: float, full: float = 1.0) -> LinearFrame:
    signal = np.minimum(radiance * t, full).astype(np.float32)
    return LinearFrame(signal, signal >= full, signal <= 0.0, t, 1.0)


def test_hdr_merge_recovers_a_scene_no_single_exposure_holds():
    rad = np.geomspace(1e-2, 5e2, 64).reshape(8, 8)  # 4.7 decades
    quantum = 1.0 / 255
    frames = []
    for t in np.geomspace(1e-3, 30.0, 8):  # 4.4x steps: some frame holds every pixel at code >= 58
        s = np.rint(np.minimum(rad * t, 1.0) / quantum) * quantum  # 8-bit codes, rounded
        frames.append(LinearFrame(s.astype(np.float32), s >= 1.0, s <= 0.0, t, 1.0))
    assert is_bracketed(frames) and len(brackets(frames)) == 1
    avg = merge_visit(frames)
    assert not (avg.saturated | avg.black).any()
    # the t-weighted mean leans on the longest unclipped exposure (codes >= 58, rounding error < 0.9 %);
    # shorter ones (codes >= 13) add a little of their larger rounding error
    err = np.abs(avg.radiance / rad - 1)
    assert err.max() < 0.03 and err.mean() < 0.01
    for single in frames:
        clipped = single.saturated | single.black
        assert clipped.mean() > 0.25  # each exposure alone loses a quarter of the scene


def test_two_brackets_give_two_merged_images_for_the_frame_error():
    rad = np.full((4, 4), 2.0)
    frames = [_frame(rad, t) for t in (0.1, 1.0)] * 2
    avg = merge_visit(frames)
    assert len(avg.frames) == 2 and np.allclose(avg.radiance, 2.0)
    # the saturated long exposure (2.0 * 1.0 > 1) is left out: the short one alone
    assert not avg.saturated.any()


def test_a_pixel_no_exposure_measures_is_flagged():
    rad = np.array([[1e4, 1.0]])
    avg = merge_visit([_frame(rad, 0.1), _frame(rad, 0.5)])
    assert avg.saturated[0, 0] and not avg.saturated[0, 1]


def test_flat_field_round_trip_and_correction(tmp_path):
    rng = np.random.default_rng(1)
    truth = 1.0 - 0.2 * np.linspace(0, 1, 40)[None, :] * np.ones((30, 1))
    flat = make_flat(
        [truth * 3.0 * (1 + 0.001 * rng.standard_normal(truth.shape)) for _ in range(8)], {"frames": 8}
    )
    centre = truth[13:17, 18:22].mean()
    assert np.allclose(flat.flat, truth / centre, rtol=0.003)
    path = tmp_path / "flat.npz"
    sha = write_flat(path, flat)
    back, sha2 = read_flat(path)
    assert sha == sha2 and np.array_equal(back.flat, flat.flat) and back.meta["frames"] == 8
    with pytest.raises(ValueError, match="never overwritten"):
        write_flat(path, flat)
    frame = LinearFrame(
        (truth * 0.5).astype(np.float32), np.zeros_like(truth, bool), np.zeros_like(truth, bool)
    )
    out = apply_flat(frame, back)
    assert np.allclose(out.signal, 0.5 * centre, rtol=0.003)
    mask = np.zeros(truth.shape, bool)
    mask[:, -5:] = True
    assert window_correction(back, mask) == pytest.approx(float((truth / centre)[mask].mean()), rel=0.003)
    with pytest.raises(ValueError, match="differs from the flat"):
        apply_flat(
            LinearFrame(np.zeros((3, 3), np.float32), np.zeros((3, 3), bool), np.zeros((3, 3), bool)),
            back,
            "f.png",
        )


def test_a_bad_flat_file_is_refused(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a flat-field file"):
        read_flat(bad)
    with pytest.raises(ValueError, match="not found"):
        read_flat(tmp_path / "missing.npz")


def _curve() -> ResponseCurve:
    z = np.arange(256, dtype=float)
    g = (z / 128.0) ** 2.2
    return ResponseCurve(
        "robertson",
        g[:, None],
        0.01 * g[:, None],
        np.full((256, 1), 100),
        (1, 254),
        [0.01, 0.02],
        {"model": "test"},
    )


def test_response_file_round_trip_and_linearisation(tmp_path):
    path = tmp_path / "r.json"
    sha = write_response(path, _curve())
    curve, sha2 = read_response(path)
    assert sha == sha2 and curve.valid_codes == (1, 254) and curve.camera == {"model": "test"}
    px = np.array([[0, 64, 128, 255]], dtype=np.uint8)
    lin, sat, blk = linearise_pixels(px, {"pixel_format": "srgb8"}, f"file:{path}")
    assert np.allclose(lin, [[0.0, 0.5**2.2, 1.0, (255 / 128) ** 2.2]], rtol=1e-6)
    assert sat.tolist() == [[False, False, False, True]] and blk.tolist() == [[True, False, False, False]]


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d.update(format="x"), "not a response file"),
        (lambda d: d["channels"][0].update(linear=[1.0] * 10), "256 numbers"),
        (lambda d: d["channels"][0]["linear"].__setitem__(5, 1e9), "non-decreasing"),
        (lambda d: d.update(valid_codes=[200, 100]), "valid_codes"),
    ],
)
def test_a_malformed_response_file_names_its_fault(tmp_path, edit, needle):
    doc = _curve().to_json()
    edit(doc)
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=needle):
        read_response(path)


def test_white_reference_factor_follows_w1_and_w2():
    mean, se = white_radiance([100.0, 100.0], [1.0, 1.0])
    assert mean == 100.0 and se == pytest.approx(1 / math.sqrt(2))
    rows = [
        SimpleNamespace(
            angle_deg=0.0, measured_deg=0.0, radiance=50.0, radiance_stderr=0.5, valid=True, reason=""
        ),
        SimpleNamespace(
            angle_deg=60.0, measured_deg=60.0, radiance=10.0, radiance_stderr=0.1, valid=True, reason=""
        ),
        SimpleNamespace(
            angle_deg=89.0, measured_deg=89.0, radiance=1.0, radiance_stderr=0.1, valid=True, reason=""
        ),
    ]
    f = reflectance_factors(rows, (100.0, 1.0), 60.0, 0.99, 0.0099)
    assert f[0]["reflectance_factor"] == pytest.approx(0.5 * 0.99 * 0.5)
    assert f[1]["reflectance_factor"] == pytest.approx(0.1 * 0.99)
    assert f[0]["stderr"] / f[0]["reflectance_factor"] == pytest.approx(math.sqrt(3) * 0.01)
    assert f[0]["brdf_sr"] == pytest.approx(f[0]["reflectance_factor"] / math.pi)
    assert f[2]["reflectance_factor"] is None  # grazing: cos < MIN_COS


def test_a_colour_response_linearises_each_channel_with_its_curve(tmp_path):
    z = np.arange(256, dtype=float)
    g = np.stack([(z / 128.0) ** p for p in (1.0, 2.0, 3.0)], axis=1)
    curve = ResponseCurve("robertson", g, 0.01 * g, np.full((256, 3), 100), (1, 254), [0.01, 0.02])
    path = tmp_path / "rgb.json"
    write_response(path, curve)
    px = np.full((1, 1, 3), 64, dtype=np.uint8)
    lin, _, _ = linearise_pixels(px, {"pixel_format": "srgb8"}, f"file:{path}")
    assert lin[0, 0] == pytest.approx((0.5 + 0.25 + 0.125) / 3, rel=1e-6)


def test_the_white_level_is_interpolated_in_time_w3():
    from analysis.radiometry.white import white_level

    level = white_level([100.0, 0.0], [90.0, 100.0], [0.3, 0.4])  # out of time order on purpose
    assert level.times == (0.0, 100.0) and level.interpolate
    mean, se = level.at(25.0)
    assert mean == pytest.approx(97.5) and se == pytest.approx(math.hypot(0.75 * 0.4, 0.25 * 0.3))
    assert level.at(-5.0)[0] == 100.0 and level.at(500.0)[0] == 90.0  # held outside the visits
    d = level.drift()
    assert d["relative_change"] == pytest.approx(-0.1) and d["per_minute"] == pytest.approx(-0.1 / (100 / 60))
    flat = white_level([0.0, 100.0], [90.0, 100.0], [0.3, 0.4], interpolate=False)
    assert flat.at(0.0) == pytest.approx(white_radiance([90.0, 100.0], [0.3, 0.4]))
    assert white_level([None], [50.0], [1.0]).drift() is None


def test_a_reflectance_factor_uses_the_white_level_of_its_time():
    from analysis.radiometry.white import white_level

    rows = [
        SimpleNamespace(
            angle_deg=a, measured_deg=a, radiance=50.0, radiance_stderr=0.0, valid=True, reason=""
        )
        for a in (0.0, 10.0)
    ]
    level = white_level([0.0, 60.0], [100.0, 80.0], [1e-9, 1e-9])
    f = reflectance_factors(rows, level, 0.0, 1.0, 0.0, times=[0.0, 60.0])
    assert f[0]["reflectance_factor"] == pytest.approx(0.5) and f[0]["white_radiance"] == pytest.approx(100.0)
    assert f[1]["reflectance_factor"] == pytest.approx(50.0 / 80.0 / math.cos(math.radians(10.0)))


def test_the_mean_preserving_correction_removes_the_regression_bias_r3():
    """Codes of a linear 8-bit camera (noise 1 code) at levels spread over 5 stops: Robertson's
    conditional mean E[x | z] leans low at the dark codes; eq. R3 restores E[g(z) | x] = x. Judged
    over codes 8..15: below, the correction's knots lie closer than the noise lets eq. R3 resolve
    (there it oscillates; the webcam's windows sit at codes >= 6, its dark angles are invalid)."""
    from analysis.radiometry.response import mean_preserving

    rng = np.random.default_rng(4)
    times = 2.0 ** np.arange(-6.0, 1.01, 0.25)
    e = rng.uniform(20.0, 250.0, 20000)  # code per unit time; the brightest clip at t = 1
    x = e[None, :] * times[:, None]
    codes = np.clip(np.rint(x + rng.normal(0.0, 1.0, x.shape)), 0, 255).astype(np.uint8)
    z = np.arange(256, dtype=float)
    num = np.bincount(codes.ravel(), x.ravel(), minlength=256)
    den = np.bincount(codes.ravel(), minlength=256)
    cond = np.where(den > 0, num / np.maximum(den, 1), z)  # E[x | z], the statistic Robertson estimates
    cond = np.maximum.accumulate(cond / cond[128])
    fixed = mean_preserving(cond, codes, times, 128)
    truth = z / 128.0
    codes_ = np.arange(8, 16)
    before = np.abs(cond[codes_] / truth[codes_] - 1).mean()
    after = np.abs(fixed[codes_] / truth[codes_] - 1).mean()
    assert before > 0.005 and after < before / 3, (before, after)


def test_widening_a_fit_keeps_its_log_space_interval_shape():
    from analysis.fitting.result import FitParam
    from analysis.radiometry.propagate import widen

    p = FitParam("slope", 0.5, 0.01, (0.5 * math.exp(-0.0392), 0.5 * math.exp(0.0392)), log_space=True)
    fit = SimpleNamespace(params={"slope": p})
    import dataclasses

    @dataclasses.dataclass
    class _Fit:
        params: dict

    out = widen(_Fit({"slope": p}), {"slope": 0.01})
    q = out.params["slope"]
    assert q.stderr == pytest.approx(0.01 * math.sqrt(2))
    assert q.ci95[1] / q.value == pytest.approx(math.exp(0.0392 * math.sqrt(2)))
    assert q.ci95[0] * q.ci95[1] == pytest.approx(q.value**2)
    assert fit.params["slope"] is p  # the input is not changed
