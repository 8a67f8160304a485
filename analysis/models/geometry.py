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
    _raise_bad_polar(name, t)
    return t


def _raise_bad_polar(name: str, t: np.ndarray) -> None:
    """ValueError naming the first polar angle of `t` that is not finite in [0, 90] deg (none: return)."""
    bad = ~np.isfinite(t) | (t < 0.0) | (t > 90.0)
    if np.any(bad):
        first = float(t[bad].flat[0]) if t.ndim else float(t)
        raise ValueError(f"{name} must be in [0, 90] degrees (got {first!r})")


def check_azimuth(name: str, phi: ArrayLike) -> np.ndarray:
    """phi as a float array, raising ValueError unless finite and in [-360, 360] deg."""
    p = np.asarray(phi, dtype=float)
    if p.size and np.maximum.reduce(np.abs(p), axis=None) <= 360.0:
        return p  # NaN fails the comparison
    bad = ~np.isfinite(p) | (np.abs(p) > 360.0)
    if np.any(bad):
        first = float(p[bad].flat[0]) if p.ndim else float(p)
        raise ValueError(f"{name} must be in [-360, 360] degrees (got {first!r})")
    return p


class _Polar:
    """A checked polar angle t in [0, 90] deg whose cosine and sine are computed on first use, bitwise
    equal to `cosd` and `sind` there: below 45 deg from the angle itself, above from its exact
    complement 90 - t (`r` = that angle in radians, computed by the check)."""

    __slots__ = ("_c", "_cos_r", "_low", "_r", "_s", "_sin_r", "t")

    def __init__(self, t: np.ndarray, r: np.ndarray) -> None:
        self.t, self._r = t, r
        self._c: np.ndarray | None = None
        self._s: np.ndarray | None = None
        self._low: np.ndarray | None = None

    def _trig(self) -> np.ndarray:
        """t <= 45 deg (where cos t = cos r), with cos r and sin r; computed once."""
        if self._low is None:
            self._cos_r, self._sin_r = np.cos(self._r), np.sin(self._r)
            self._low = self.t <= _FORTY_FIVE
        return self._low

    @property
    def cos(self) -> np.ndarray:
        """cosd(t)."""
        if self._c is None:
            low = self._trig()
            self._c = np.where(low, self._cos_r, self._sin_r)
        return self._c

    @property
    def sin(self) -> np.ndarray:
        """sind(t)."""
        if self._s is None:
            low = self._trig()
            self._s = np.where(low, self._sin_r, self._cos_r)
        return self._s


def _polar(name: str, theta: ArrayLike) -> _Polar:
    """theta checked (finite, in [0, 90] deg; ValueError naming `name` and the first bad value) in one
    comparison: min(t, 90 - t) >= 0 holds exactly for t in [0, 90] (NaN and +-inf fail it), and
    min(t, 90 - t) in radians is the argument of the cosine and sine."""
    t = np.asarray(theta, dtype=float)
    m = np.minimum(t, _NINETY - t)
    if not (t.size and np.count_nonzero(m >= _ZERO) == m.size):  # NaN fails the comparison
        _raise_bad_polar(name, t)
    return _Polar(t, np.deg2rad(m))


_ZERO = np.array(0.0)
_NINETY = np.array(90.0)  # 0-d arrays: the same arithmetic as the Python floats, without their conversion
_FORTY_FIVE = np.array(45.0)


class Geometry:
    """Sines and cosines of one broadcast set of directions (dimensionless, B-K convention).

    ci, si: cos/sin theta_i; cr, sr: cos/sin theta_r; cp, sp: cos/sin phi_r, each of the broadcast
    `shape`. Derived (wave-vector components divided by k = 2 pi / lambda):
      vx/k = si - sr cp, vy/k = -sr sp, -vz/k = ci + cr (= ``csum``), rho = |vxy|/k.
    Built by `geometry` from checked angles, every field is computed on first use and kept (a model
    that needs cos theta_i only computes neither sin theta_i nor anything of theta_r or phi_r);
    `colocated` (theta_r = theta_i, phi_r = 180 deg by construction) lets the derived fields skip
    the terms that are exact there (cp = -1, sp = 0). `Geometry(ci, si, cr, sr, cp, sp)` takes the
    six arrays as they are."""

    # computed on first use: None until then (class defaults; an instance holds what it has computed)
    _ci = _si = _cr = _sr = _cp = _sp = _csum = _rho = _num = None
    _no_grazing: bool | None = None
    _regular: bool | None = None
    _ti: _Polar | None = None
    _tr: _Polar | None = None
    _azimuth: np.ndarray | float | None = None

    def __init__(self, ci: np.ndarray, si: np.ndarray, cr: np.ndarray, sr: np.ndarray, cp: np.ndarray,
                 sp: np.ndarray) -> None:
        """The geometry of six given arrays of one shape (no check, nothing computed)."""
        self._ci, self._si, self._cr, self._sr, self._cp, self._sp = ci, si, cr, sr, cp, sp
        self.colocated = False
        self.shape: tuple[int, ...] = np.shape(ci)

    @classmethod
    def _lazy(cls, ti: _Polar, tr: _Polar | None = None, phi: np.ndarray | float | None = None) -> Geometry:
        """The geometry of checked angles, each field computed on first use (`geometry`)."""
        g = cls.__new__(cls)
        g._ti = ti
        if tr is None:
            g.colocated = True
            g.shape = ti.t.shape
            return g
        g._tr, g._azimuth, g.colocated = tr, phi, False
        shapes = (ti.t.shape, tr.t.shape, np.shape(phi))
        try:
            g.shape = np.broadcast_shapes(*shapes)
        except ValueError:
            msg = "theta_i, theta_r and phi_r do not broadcast together (shapes {}, {}, {})"
            raise ValueError(msg.format(*shapes)) from None
        return g

    def _full(self, x: np.ndarray) -> np.ndarray:
        """x broadcast to the geometry's shape (itself when it has it)."""
        return x if x.shape == self.shape else np.broadcast_to(x, self.shape)

    @property
    def ci(self) -> np.ndarray:
        """cos theta_i."""
        if self._ci is None:
            self._ci = self._full(self._ti.cos)  # type: ignore[union-attr]
        return self._ci

    @property
    def si(self) -> np.ndarray:
        """sin theta_i."""
        if self._si is None:
            self._si = self._full(self._ti.sin)  # type: ignore[union-attr]
        return self._si

    @property
    def cr(self) -> np.ndarray:
        """cos theta_r (cos theta_i co-located)."""
        if self._cr is None:
            self._cr = self.ci if self._tr is None else self._full(self._tr.cos)
        return self._cr

    @property
    def sr(self) -> np.ndarray:
        """sin theta_r (sin theta_i co-located)."""
        if self._sr is None:
            self._sr = self.si if self._tr is None else self._full(self._tr.sin)
        return self._sr

    def _phi_cos_sin(self) -> None:
        if self.colocated:  # phi_r = 180 deg
            self._cp, self._sp = np.full(self.shape, -1.0), np.zeros(self.shape)
        else:
            cp, sp = _azimuth_cos_sin(self._azimuth)
            self._cp, self._sp = self._full(cp), self._full(sp)

    @property
    def cp(self) -> np.ndarray:
        """cos phi_r."""
        if self._cp is None:
            self._phi_cos_sin()
        return self._cp  # type: ignore[return-value]

    @property
    def sp(self) -> np.ndarray:
        """sin phi_r."""
        if self._sp is None:
            self._phi_cos_sin()
        return self._sp  # type: ignore[return-value]

    @property
    def csum(self) -> np.ndarray:
        """-vz / k = cos theta_i + cos theta_r (in [0, 2]); computed once."""
        if self._csum is None:
            self._csum = self.ci + self.cr
        return self._csum

    @property
    def rho(self) -> np.ndarray:
        """|v_xy| / k = sqrt((si - sr cos phi_r)^2 + (sr sin phi_r)^2) (in [0, 2]); computed once.
        Co-located |si + si|, bitwise the same (si - si (-1) = si + si, hypot(x, 0) = |x|)."""
        if self._rho is None:
            if self.colocated:
                si = self.si
                self._rho = np.abs(si + si)
            else:
                self._rho = np.hypot(self.si - self.sr * self.cp, self.sr * self.sp)
        return self._rho

    @property
    def beckmann_numerator(self) -> np.ndarray:
        """1 + cos ti cos tr - sin ti sin tr cos phi_r, the numerator of F (Eq. 2), in [0, 3]; computed
        once. Co-located (1 + ci ci) + si si, bitwise the same (x - y (-1) = x + y)."""
        if self._num is None:
            if self.colocated:
                ci, si = self.ci, self.si
                self._num = (1.0 + ci * ci) + si * si
            else:
                self._num = 1.0 + self.ci * self.cr - self.si * self.sr * self.cp
        return self._num

    @property
    def tilt_ratio(self) -> np.ndarray:
        """rho / csum = |vxy| / |vz| (tan theta co-located); inf where csum = 0 < rho, 0 at 0/0."""
        rho, cs = self.rho, self.csum
        safe = np.where(cs > 0, cs, 1.0)
        return np.where(cs > 0, rho / safe, np.where(rho > 0, np.inf, 0.0))

    @property
    def no_grazing(self) -> bool:
        """cos theta_i > 0 and cos theta_r > 0 everywhere (no direction at 90 deg; True when empty);
        computed once."""
        if self._no_grazing is None:
            ok = self._positive(self.ci)
            if ok and not self.colocated:
                ok = self._positive(self.cr)
            self._no_grazing = ok
        return self._no_grazing

    def _positive(self, c: np.ndarray) -> bool:
        """Every element of `c` > 0 (True when empty): of checked angles' cosines (in [0, 1]) counted
        as nonzero (cheaper than a reduction), else by the minimum."""
        if self._ti is not None:
            return bool(np.count_nonzero(c) == c.size)
        return bool(c.size == 0 or np.minimum.reduce(c, axis=None) > 0.0)

    @property
    def regular(self) -> bool:
        """cos theta_i > 0 and cos theta_i + cos theta_r > 0 everywhere: none of the singular points
        that the reference implementations treat as limits (True when empty); computed once.
        Co-located it is `no_grazing` (ci + ci > 0 exactly where ci > 0)."""
        if self._regular is None:
            if self.colocated:
                self._regular = self.no_grazing
            else:
                self._regular = self._positive(self.ci) and self._positive(self.csum)
        return self._regular

    def __repr__(self) -> str:
        """Shape and whether co-located (the arrays are computed on first use)."""
        return f"Geometry(shape={self.shape}, colocated={self.colocated})"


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
    phi_r = 180 deg, `phi_r` unused). Raises ValueError for polar angles outside [0, 90] deg, azimuths
    outside [-360, 360] deg or angles that do not broadcast. The angles are checked here; sines and
    cosines are computed when a model first asks for them."""
    ti = _polar("theta_i", theta_i)
    if theta_r is None:
        return Geometry._lazy(ti)
    tr = _polar("theta_r", theta_r)
    phi = check_azimuth("phi_r", phi_r)
    return Geometry._lazy(ti, tr, phi)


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
