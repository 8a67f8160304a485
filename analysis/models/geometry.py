"""The canonical scattering geometry (B-K convention of models.md) in degrees at the interface.

theta_i, theta_r in [0, 90] degrees, phi_r the reflected azimuth in degrees with the incident
azimuth at 180 deg: phi_r = 0 with theta_r = theta_i is the specular direction, phi_r = 180 with
theta_r = theta_i is back-scatter (the co-located rig of the paper).

Trigonometric functions are evaluated *in degrees* with exact values at multiples of 90 deg, and the
cosine of an angle close to 90 deg is computed as the sine of its (exactly representable)
complement, so cos(90 deg) is exactly 0 and cos(89.99999 deg) keeps full relative precision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

ArrayLike = float | np.ndarray


def sind(x: ArrayLike) -> np.ndarray:
    """sin of an angle in degrees, exact at multiples of 90 deg, full relative precision elsewhere."""
    x = np.asarray(x, dtype=float)
    r = np.mod(x, 360.0)
    q = np.rint(r / 90.0)  # quadrant 0..4
    d = np.deg2rad(r - 90.0 * q)  # |d| <= 45 deg, computed exactly for r near a multiple of 90
    qi = q.astype(np.int64) % 4
    s, c = np.sin(d), np.cos(d)
    return np.choose(qi, [s, c, -s, -c]) + 0.0  # + 0.0 turns -0.0 into 0.0


def cosd(x: ArrayLike) -> np.ndarray:
    """cos of an angle in degrees, exact at multiples of 90 deg, full relative precision elsewhere."""
    x = np.asarray(x, dtype=float)
    r = np.mod(x, 360.0)
    q = np.rint(r / 90.0)
    d = np.deg2rad(r - 90.0 * q)
    qi = q.astype(np.int64) % 4
    s, c = np.sin(d), np.cos(d)
    return np.choose(qi, [c, -s, -c, s]) + 0.0


def check_polar(name: str, theta: ArrayLike) -> np.ndarray:
    """theta as a float array, raising ValueError unless every value is finite and in [0, 90] deg."""
    t = np.asarray(theta, dtype=float)
    if t.size and np.minimum.reduce(t, axis=None) >= 0.0 and np.maximum.reduce(t, axis=None) <= 90.0:
        return t  # NaN fails both comparisons
    bad = ~np.isfinite(t) | (t < 0.0) | (t > 90.0)
    if np.any(bad):
        first = float(t[bad].flat[0]) if t.ndim else float(t)
        raise ValueError(f"{name} must be in [0, 90] degrees (got {first!r})")
    return t


def check_azimuth(name: str, phi: ArrayLike) -> np.ndarray:
    """phi as a float array, raising ValueError unless finite and in [-360, 360] deg."""
    p = np.asarray(phi, dtype=float)
    bad = ~np.isfinite(p) | (np.abs(p) > 360.0)
    if np.any(bad):
        first = float(p[bad].flat[0]) if p.ndim else float(p)
        raise ValueError(f"{name} must be in [-360, 360] degrees (got {first!r})")
    return p


@dataclass(frozen=True)
class Geometry:
    """Sines and cosines of one broadcast set of directions (dimensionless, B-K convention).

    ci, si: cos/sin theta_i; cr, sr: cos/sin theta_r; cp, sp: cos/sin phi_r.
    Derived (wave-vector components divided by k = 2 pi / lambda):
      vx/k = si - sr cp, vy/k = -sr sp, -vz/k = ci + cr (= ``csum``), rho = |vxy|/k.
    """

    ci: np.ndarray
    si: np.ndarray
    cr: np.ndarray
    sr: np.ndarray
    cp: np.ndarray
    sp: np.ndarray

    @property
    def csum(self) -> np.ndarray:
        """-vz / k = cos theta_i + cos theta_r (in [0, 2]); computed once."""
        cached = self.__dict__.get("_csum")
        if cached is None:
            cached = self.ci + self.cr
            object.__setattr__(self, "_csum", cached)
        return cached

    @property
    def rho(self) -> np.ndarray:
        """|v_xy| / k = sqrt((si - sr cos phi_r)^2 + (sr sin phi_r)^2) (in [0, 2]); computed once."""
        cached = self.__dict__.get("_rho")
        if cached is None:
            cached = np.hypot(self.si - self.sr * self.cp, self.sr * self.sp)
            object.__setattr__(self, "_rho", cached)
        return cached

    @property
    def beckmann_numerator(self) -> np.ndarray:
        """1 + cos ti cos tr - sin ti sin tr cos phi_r, the numerator of F (Eq. 2), in [0, 3]."""
        return 1.0 + self.ci * self.cr - self.si * self.sr * self.cp

    @property
    def tilt_ratio(self) -> np.ndarray:
        """rho / csum = |vxy| / |vz| (tan theta co-located); inf where csum = 0 < rho, 0 at 0/0."""
        rho, cs = self.rho, self.csum
        safe = np.where(cs > 0, cs, 1.0)
        return np.where(cs > 0, rho / safe, np.where(rho > 0, np.inf, 0.0))


def _polar_cos_sin(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cosd, sind of polar angles already checked to lie in [0, 90] deg, bitwise equal to `cosd` and
    `sind` there: below 45 deg from the angle itself, above from its exact complement 90 - t."""
    r = np.deg2rad(np.minimum(t, 90.0 - t))  # t itself up to 45 deg, else 90 - t (exact there)
    c, s = np.cos(r), np.sin(r)
    low = t <= 45.0
    return np.where(low, c, s), np.where(low, s, c)


def _azimuth_cos_sin(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cosd, sind of azimuths; the in-plane values 0 and 180 deg (every measurement of the rigs in
    `RIGS`) without trigonometry."""
    if phi.ndim == 0 and float(phi) == 180.0:
        return np.asarray(-1.0), np.asarray(0.0)
    back = phi == 180.0
    if np.all(back | (phi == 0.0)):
        return np.where(back, -1.0, 1.0), np.zeros(phi.shape)
    return cosd(phi), sind(phi)


def geometry(theta_i: ArrayLike, theta_r: ArrayLike | None = None, phi_r: ArrayLike = 180.0) -> Geometry:
    """Geometry from angles in degrees; ``theta_r=None`` is the co-located rig (theta_r = theta_i,
    phi_r = 180 deg). Raises ValueError for polar angles outside [0, 90] deg."""
    ti = check_polar("theta_i", theta_i)
    ci, si = _polar_cos_sin(ti)
    if theta_r is None:
        return Geometry(ci, si, ci, si, np.full(ci.shape, -1.0), np.zeros(ci.shape))
    tr = check_polar("theta_r", theta_r)
    cr, sr = _polar_cos_sin(tr)
    cp, sp = _azimuth_cos_sin(check_azimuth("phi_r", phi_r))
    ci, si, cr, sr, cp, sp = np.broadcast_arrays(ci, si, cr, sr, cp, sp)
    return Geometry(ci, si, cr, sr, cp, sp)


def colocated(theta: ArrayLike) -> Geometry:
    """The paper's rig: light and camera both along z, sample tilted by theta (deg)."""
    return geometry(theta)


def camera_on_normal(theta_i: ArrayLike) -> Geometry:
    """Camera fixed on the sample normal (theta_r = 0), light at theta_i (deg)."""
    ti = check_polar("theta_i", theta_i)
    return geometry(ti, np.zeros_like(ti), 180.0)


RIGS = ("colocated", "bistatic", "normal")


def camera_direction_deg(rig: str, camera_angle_deg: float, stage_deg: ArrayLike) -> np.ndarray:
    """The camera's direction alpha in the lab (degrees from the light, in the plane of incidence)
    at stage angle(s) `stage_deg`: 0 (co-located), `camera_angle_deg` (bistatic, fixed in the lab)
    or the stage angle itself (normal: the camera rides on the sample normal)."""
    theta = np.asarray(stage_deg, dtype=float)
    if rig == "colocated":
        return np.zeros_like(theta)
    if rig == "bistatic":
        return np.full_like(theta, float(camera_angle_deg))
    if rig == "normal":
        return theta.copy()
    raise ValueError(f"geometry.rig must be one of {', '.join(RIGS)} (got {rig!r})")


def measurement_angles(
    rig: str, camera_angle_deg: float, stage_deg: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta_i, theta_r, phi_r) in degrees of the measurements at stage angle(s) `stage_deg`.

    Lab frame of sim/scene.py: the light along z, the sample normal n = (sin theta, 0, cos theta) at
    stage angle theta, the camera along d_c = (sin alpha, 0, cos alpha) with alpha from
    `camera_direction_deg`. Then theta_i = |theta|, theta_r = |theta - alpha| (both capped at 90),
    and phi_r = 180 deg (back-scatter, B-K convention) when light and camera lie on the same side of
    the normal ((-theta)(alpha - theta) >= 0), else 0 deg. The single implementation: the
    simulator renders with it and the analysis fits with it."""
    theta = np.asarray(stage_deg, dtype=float)
    if not np.all(np.isfinite(theta)):
        raise ValueError("stage angles must be finite")
    alpha = camera_direction_deg(rig, camera_angle_deg, theta)
    theta_i = np.minimum(np.abs(theta), 90.0)
    theta_r = np.minimum(np.abs(theta - alpha), 90.0)
    phi_r = np.where((-theta) * (alpha - theta) >= 0.0, 180.0, 0.0)
    return theta_i, theta_r, phi_r


def is_colocated(theta_i: ArrayLike, theta_r: ArrayLike | None, phi_r: ArrayLike | None) -> bool:
    """True when every measurement has theta_r = theta_i and phi_r = 180 deg (or theta_r is None)."""
    if theta_r is None:
        return True
    ti, tr = np.asarray(theta_i, dtype=float), np.asarray(theta_r, dtype=float)
    phi = np.asarray(180.0 if phi_r is None else phi_r, dtype=float)
    same = np.all(ti == tr) and np.all((phi == 180.0) | (ti == 0.0))
    return bool(same)


@dataclass(frozen=True)
class RigGeometry:
    """Where light and camera are: the `[geometry]` section of a rig config, as plain data.

    rig: "colocated" (light and camera both along z, the paper's rig), "bistatic" (the camera fixed
    at `camera_angle_deg` from the light, in the plane of incidence) or "normal" (the camera rides
    on the sample normal, theta_r = 0). camera_angle_deg in [0, 90], used by "bistatic" only."""

    rig: str = "colocated"
    camera_angle_deg: float = 0.0

    def __post_init__(self) -> None:
        """Reject an unknown rig or a camera angle outside [0, 90] deg."""
        if self.rig not in RIGS:
            raise ValueError(f"geometry.rig must be one of {', '.join(RIGS)} (got {self.rig!r})")
        a = float(self.camera_angle_deg)
        if not (math.isfinite(a) and 0.0 <= a <= 90.0):
            raise ValueError(
                f"geometry.camera_angle_deg must be in [0, 90] degrees (got {self.camera_angle_deg!r})"
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None) -> RigGeometry:
        """From a `[geometry]` mapping (a session's recorded config); None or {} is co-located."""
        if not data:
            return cls()
        return cls(str(data.get("rig", "colocated")), float(data.get("camera_angle_deg", 0.0)))

    def angles(self, stage_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta_i, theta_r, phi_r) in degrees at stage angle(s) `stage_deg` (measurement_angles)."""
        return measurement_angles(self.rig, self.camera_angle_deg, stage_deg)

    def view_deg(self, stage_deg: ArrayLike) -> np.ndarray:
        """theta - alpha: the angle between the sample normal and the camera (foreshortening)."""
        theta = np.asarray(stage_deg, dtype=float)
        return theta - camera_direction_deg(self.rig, self.camera_angle_deg, theta)

    @property
    def colocated(self) -> bool:
        """Whether every measurement is co-located (theta_r = theta_i, phi_r = 180 deg)."""
        return self.rig == "colocated" or (self.rig == "bistatic" and self.camera_angle_deg == 0.0)

    def describe(self) -> str:
        """One line for reports."""
        if self.rig == "colocated":
            return "co-located: light and camera along one direction (theta_r = theta_i, phi_r = 180 deg)"
        if self.rig == "bistatic":
            return (f"bistatic: camera fixed at {self.camera_angle_deg:g} deg from the light in the plane of "
                    "incidence (theta_r = |theta - alpha|)")
        return "camera on the sample normal (theta_r = 0)"

    def to_dict(self) -> dict[str, Any]:
        """{"rig", "camera_angle_deg"} as recorded in sessions and reports."""
        return {"rig": self.rig, "camera_angle_deg": float(self.camera_angle_deg)}


COLOCATED = RigGeometry()
