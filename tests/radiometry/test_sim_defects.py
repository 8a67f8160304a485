"""The simulator's radiometric defects: tone curve, vignetting, the white standard and the flat
target; defaults leave frames byte-identical."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from analysis.frames import linearise_pixels
from sim.camera import SimCamera
from sim.clock import SimClock
from sim.config import SceneConfig, SensorConfig, SimCameraConfig
from sim.encode import srgb_table
from sim.sensor import tone_curve, tone_table, vignetting_map


def _scene(**sensor: object) -> SceneConfig:
    base = {"width": 96, "height": 72, "output": "png8"}
    base.update(sensor)
    return SceneConfig.model_validate(
        {
            "seed": 2,
            "sample": {"width_mm": 4.0, "height_mm": 4.0, "albedo": 0.5},
            "geometry": {"mm_per_px": 0.1},
            "sensor": base,
            "light": {"electrons_per_s": 1.0e6},
            "reference": {"reflectance": 0.9, "flat_reflectance": 0.5},
        }
    )


def _camera(scene: SceneConfig, angle: float = 0.0) -> SimCamera:
    return SimCamera(scene, SimCameraConfig(exposure_s=0.01), lambda: angle, SimClock())


@pytest.mark.parametrize(
    ("curve", "needle"),
    [([0.5], "at least 2"), ([0.0, 0.6, 0.5, 1.0], "must increase: value 2"), ([0.0, 1.2], "outside [0, 1]")],
)
def test_a_bad_curve_is_refused_with_its_reason(curve, needle):
    with pytest.raises(ValidationError, match=r"response\.curve") as err:
        SensorConfig(response={"curve": curve})
    assert needle in str(err.value)


def test_srgb_tone_table_equals_the_png8_encoder():
    assert np.array_equal(tone_table("srgb", 12, 64, 8), srgb_table(64, 4095, 4095))


def test_default_and_explicit_srgb_give_the_same_bytes():
    a = _camera(_scene()).capture()
    b = _camera(_scene(response="srgb")).capture()
    assert a.payload == b.payload and a.meta["transfer"] == "srgb"


def test_gamma_and_curve_responses_are_applied_before_quantisation():
    s = np.linspace(0.0, 1.0, 11)
    assert np.allclose(tone_curve(SensorConfig(response={"gamma": 2.0}).response, s), np.sqrt(s))
    c = SensorConfig(response={"curve": [0.0, 0.8, 1.0]}).response
    assert np.allclose(tone_curve(c, [0.25, 0.5, 0.75]), [0.4, 0.8, 0.9])
    table = tone_table(c, 12, 64, 8)
    assert table[64] == 0 and table[4095] == 255 and table[64 + 4031 // 2] == round(255 * 0.8)


def test_a_16_bit_tone_curve_is_decoded_by_the_analysis():
    scene = _scene(output="png16", bit_depth=12, response={"gamma": 2.0})
    frame = _camera(scene).capture()
    assert frame.meta["pixel_format"] == "encoded16" and frame.pixels.dtype == np.uint16
    lin, sat, blk = linearise_pixels(frame.pixels, frame.meta, "gamma", 2.0)
    ref = _camera(_scene(output="png16", bit_depth=12)).capture()
    expect = (ref.pixels.astype(float) - 64) / 4031
    centre = (slice(30, 42), slice(40, 56))
    assert abs(lin[centre].mean() / expect[centre].mean() - 1) < 2e-3


def test_vignetting_is_one_minus_v_at_the_corner_and_one_at_the_centre():
    v = vignetting_map((240, 320), 0.2)
    h2, w2 = 120.0, 160.0
    # the corner pixel's centre lies half a pixel inside the corner: V1 there
    k2 = 0.8**-0.5 - 1.0
    r2 = ((h2 - 0.5) ** 2 + (w2 - 0.5) ** 2) / (h2**2 + w2**2)
    assert v[0, 0] == pytest.approx(1.0 / (1.0 + k2 * r2) ** 2, rel=1e-6)
    assert v[0, 0] == pytest.approx(0.8, abs=0.002)
    assert v[119:121, 159:161].min() > 0.9999
    assert np.array_equal(vignetting_map((4, 4), 0.0), np.ones((4, 4), dtype=np.float32))


def test_the_flat_target_shows_the_vignetting():
    scene = _scene(output="png16", bit_depth=12, vignetting=0.3, prnu=0.0, read_noise_e=0.5)
    cam = _camera(scene)
    cam.set_target("flat")
    px = cam.capture().pixels.astype(float) - 64
    corner, centre = px[:4, :4].mean(), px[34:38, 46:50].mean()
    assert corner / centre == pytest.approx(float(vignetting_map((72, 96), 0.3)[:4, :4].mean()), rel=0.02)


@pytest.mark.parametrize("angle", [0.0, 60.0])
def test_the_white_standard_is_lambertian_with_its_reflectance(angle):
    scene = _scene(output="png16", bit_depth=16, black_level=0, gain_e_per_dn=1.0, full_well_e=60000.0)
    cam = _camera(scene, angle)
    cam.set_target("reference")
    frame = cam.capture()
    assert frame.meta["target"] == "reference"
    e = 1.0e6 * 0.01 * 0.9 * math.cos(math.radians(angle))
    centre = frame.pixels[30:42, 46:50].astype(float)
    assert centre.mean() == pytest.approx(e, rel=0.01)
    cam.set_target("sample")
    assert "target" not in cam.capture().meta


def test_a_target_without_a_reference_section_is_a_rig_error():
    from rig.protocols import RigError

    scene = _scene().model_copy(update={"reference": None})
    with pytest.raises(RigError, match="scene.reference"):
        _camera(scene).set_target("reference")
