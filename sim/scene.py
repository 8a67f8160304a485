"""Geometry of one simulated frame and the material's normalised radiance factor.

Lab frame: z points from the sample towards the light (the light is collimated along z), y is the
vertical rotation axis, x is horizontal. At stage angle theta the sample normal is
n = (sin theta, 0, cos theta). The camera looks along -d_c with d_c = (sin alpha, 0, cos alpha):

- "colocated": alpha = 0 (the paper's rig): theta_i = theta_r = |theta|, phi_r = 180 deg;
- "bistatic": alpha = camera_angle_deg fixed in the lab: theta_i = |theta|, theta_r = |theta - alpha|,
  phi_r = 180 deg when light and camera lie on the same side of the normal, else 0 deg;
- "normal": the camera rides on the sample normal (alpha = theta): theta_r = 0, theta_i = |theta|.

The angles come from `analysis.models.measurement_angles`, the implementation the analysis fits with.

Light, normal and camera all lie in the horizontal plane, so phi_r is 0 or 180 deg exactly (B-K
convention of models.md: phi_r = 180 deg is back-scatter). The sample's width foreshortens by
cos(theta - alpha) (G1); it is visible when cos(theta - alpha) > 0 and lit when cos theta > 0
(visible but unlit, e.g. the camera on the normal at 90 deg, it is a dark rectangle).

Radiance normalisation (G2): the sample's radiance in photo-electrons per second per pixel is

    L(u, v, theta) = E * albedo * tex(u, v) * f(theta_i, theta_r, phi_r; p) / f(0, 0, 180; p)

with E = light.electrons_per_s and f the material's model (analysis.models.evaluate). A white
(albedo 1) Lambertian sample at normal incidence therefore gives exactly E, and every model is
compared with its own value at 0 deg, which is what the analysis normalises by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from analysis.models.geometry import COLOCATED, RigGeometry, camera_direction_deg, measurement_angles
from sim.config import MaterialConfig, SceneConfig

# Below this projected cosine the sample is edge-on: nothing of it is visible (90 deg frame).
EDGE_ON_COS = 1e-9


@dataclass(frozen=True)
class FrameGeometry:
    """Angles of one frame (degrees) and the projection of the sample's width (G1)."""

    stage_deg: float
    theta_i: float
    theta_r: float
    phi_r: float
    camera_deg: float  # alpha, the camera direction in the lab
    cos_proj: float  # cos(theta - alpha): width factor
    sin_proj: float  # sin(theta - alpha): needed by the pinhole projection
    visible: bool  # the front face is turned towards the camera
    lit: bool = True  # the front face is turned towards the light; unlit and visible: a dark sample

    @property
    def colocated(self) -> bool:
        """True when theta_r = theta_i and phi_r = 180 deg (the model's co-located form applies)."""
        return self.camera_deg == 0.0 and self.theta_r == self.theta_i


def frame_geometry(scene: SceneConfig, angle_deg: float, rig: RigGeometry = COLOCATED) -> FrameGeometry:
    """Angles and projection for the sample at stage angle `angle_deg` (degrees, eq. G1) on `rig`
    (the config's top-level [geometry]); the angles are `analysis.models.measurement_angles`."""
    if not math.isfinite(angle_deg):
        raise ValueError(f"sample angle must be finite (got {angle_deg!r})")
    theta = float(angle_deg)
    alpha = float(camera_direction_deg(rig.rig, rig.camera_angle_deg, theta))
    ti, tr, phi = (float(a) for a in measurement_angles(rig.rig, rig.camera_angle_deg, theta))
    rel = math.radians(theta - alpha)
    cos_p, sin_p = math.cos(rel), math.sin(rel)
    if theta - alpha == 0.0:
        cos_p, sin_p = 1.0, 0.0
    lit = math.cos(math.radians(theta)) > EDGE_ON_COS and abs(theta) < 90.0
    visible = cos_p > EDGE_ON_COS and abs(theta - alpha) < 90.0
    return FrameGeometry(
        stage_deg=theta,
        theta_i=ti,
        theta_r=tr,
        phi_r=phi,
        camera_deg=alpha,
        cos_proj=cos_p,
        sin_proj=sin_p,
        visible=visible,
        lit=lit,
    )


def material_params(material: MaterialConfig) -> dict[str, float]:
    """The material's parameters with the registry's defaults filled in for omitted ones."""
    from analysis.models import resolve

    values = dict(resolve(material.model).defaults())
    values.update(material.params)
    return values


def roughness_key(material: MaterialConfig) -> str:
    """The parameter a slope map multiplies: `slope`, else `sigma` (so that m = sigma/T scales)."""
    params = material_params(material)
    if "slope" in params:
        return "slope"
    if "sigma" in params and "T" in params:
        return "sigma"
    raise ValueError(
        f"scene.texture.slope_map: material {material.model!r} has no 'slope' or 'sigma'/'T' parameter"
    )


def base_slope(material: MaterialConfig) -> float:
    """The material's RMS slope m (= slope, or sigma / T)."""
    key = roughness_key(material)
    params = material_params(material)
    if key == "slope":
        return float(params["slope"])
    return float(params["sigma"]) / float(params["T"])


def _evaluate(model: str, theta_i: Any, theta_r: Any, phi_r: Any, params: dict[str, Any]) -> np.ndarray:
    from analysis.models import evaluate

    return np.asarray(evaluate(model, theta_i, theta_r, phi_r, **params), dtype=float)


def model_factor(
    material: MaterialConfig,
    theta_i: Any,
    theta_r: Any = None,
    phi_r: Any = 180.0,
    multiplier: Any = None,
) -> np.ndarray:
    """f(theta_i, theta_r, phi_r; p) / f(0, 0, 180; p) of eq. G2 (degrees; broadcasting).

    theta_r = None means co-located. `multiplier` scales the roughness parameter (slope map, eq. S1);
    it may be an array (one evaluation per element). Non-finite model values (the Beckmann F^2
    forms diverge at 90 deg) are returned as they are; callers keep them out of frames.
    """
    params: dict[str, Any] = material_params(material)
    if multiplier is not None:
        key = roughness_key(material)
        params[key] = params[key] * np.asarray(multiplier, dtype=float)
    ti = np.clip(np.asarray(theta_i, dtype=float), 0.0, 90.0)
    tr = None if theta_r is None else np.clip(np.asarray(theta_r, dtype=float), 0.0, 90.0)
    value = _evaluate(material.model, ti, tr, phi_r, params)
    ref = _evaluate(material.model, 0.0, None, 180.0, params)
    if not np.all(np.isfinite(ref) & (ref > 0.0)):
        raise ValueError(
            f"scene.material: model {material.model!r} is not positive and finite at 0 deg; "
            "cannot normalise the radiance"
        )
    return value / ref
