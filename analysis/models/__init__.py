"""Reflectance models of models.md: Lambert, Oren-Nayar, Wolff, Wolff-Nayar-Oren and the
Beckmann-Kirchhoff family (series / slightly rough / very rough x bk / vh / fresnel factor x
Gaussian / exponential correlation), with a registry, ``evaluate`` and ``check_params``.

Angles in degrees, lengths in micrometres. See ``registry`` for the public entry points,
``prepare`` for a model bound to one geometry and ``geometry.measurement_angles`` for the angles
of each rig.
"""

from .bk_series import DEFAULT_TOL, SeriesResult, exponential_series, gaussian_series
from .geometry import (
    COLOCATED,
    RIGS,
    Geometry,
    RigGeometry,
    camera_direction_deg,
    camera_on_normal,
    colocated,
    geometry,
    is_colocated,
    measurement_angles,
)
from .prepare import PreparedModel, prepare
from .registry import (
    ALIASES,
    REGISTRY,
    ModelKnowledge,
    ModelSpec,
    ParamSpec,
    Validity,
    check_params,
    evaluate,
    register,
    resolve,
    roughness_g,
    unregister,
)
from .two_image import slope_estimate, slope_from_two_images

__all__ = [
    "COLOCATED",
    "ALIASES",
    "DEFAULT_TOL",
    "REGISTRY",
    "Geometry",
    "ModelKnowledge",
    "ModelSpec",
    "ParamSpec",
    "PreparedModel",
    "RIGS",
    "RigGeometry",
    "SeriesResult",
    "Validity",
    "camera_direction_deg",
    "camera_on_normal",
    "check_params",
    "colocated",
    "evaluate",
    "exponential_series",
    "gaussian_series",
    "geometry",
    "is_colocated",
    "measurement_angles",
    "prepare",
    "register",
    "resolve",
    "roughness_g",
    "slope_estimate",
    "slope_from_two_images",
    "unregister",
]
