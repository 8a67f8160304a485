"""The plain data object every table reader returns: one set of bidirectional measurements.

Geometry is in degrees in the models' convention (models.md, "Geometry"): theta_i and theta_r in
[0, 90], phi_r the reflected azimuth with the incident azimuth at 180 deg, so that phi_r = 180 with
theta_r = theta_i is back-scatter (the co-located rig) and phi_r = 0 with theta_r = theta_i is the
specular direction. `value` is radiance in the fitted models' units (any common scale: the fits
have a free scale); a BRDF column has already been multiplied by cos theta_i (radiance = BRDF *
E0 cos theta_i, models.md "Units"), which `source["value"]` states.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

IN_PLANE_TOL_DEG = 1e-3  # |sin phi_r| below sin(1e-3 deg): the reflected direction is in the plane


@dataclass(frozen=True)
class Excluded:
    """A measurement that is not fitted: its row in the source (1-based data row; CUReT: the
    measurement index of table.txt) and why."""

    row: int
    reason: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"row": int(self.row), "reason": str(self.reason)}


@dataclass
class Table:
    """Bidirectional measurements of one sample (degrees; see the module docstring).

    rows: the source row of each kept measurement (1-based data rows; CUReT measurement index);
    stderr: standard errors in the units of `value`, or None when the source gives none (the fit
    then estimates an error model from the data, analysis.fitting.misfit)."""

    name: str
    theta_i: np.ndarray
    theta_r: np.ndarray
    phi_r: np.ndarray
    value: np.ndarray
    stderr: np.ndarray | None
    rows: np.ndarray
    excluded: list[Excluded] = field(default_factory=list)
    source: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.value.shape
        for key in ("theta_i", "theta_r", "phi_r", "rows"):
            if getattr(self, key).shape != n:
                raise ValueError(f"table {self.name}: {key} has shape {getattr(self, key).shape}, value {n}")
        if self.stderr is not None and self.stderr.shape != n:
            raise ValueError(f"table {self.name}: stderr has shape {self.stderr.shape}, value {n}")

    @property
    def n(self) -> int:
        """Number of kept measurements."""
        return int(self.value.size)

    def in_plane(self) -> np.ndarray:
        """Mask of the measurements whose reflected direction lies in the plane of incidence
        (phi_r = 0 or 180 deg, or either direction on the normal)."""
        s = np.abs(np.sin(np.radians(self.phi_r)))
        on_normal = (self.theta_i == 0.0) | (self.theta_r == 0.0)
        return (s <= np.sin(np.radians(IN_PLANE_TOL_DEG))) | on_normal

    def signed_theta_r(self) -> np.ndarray:
        """theta_r with the sign of its side in the plane of incidence: positive on the light's side
        (back-scatter half, phi_r = 180), negative on the specular side (phi_r = 0)."""
        return np.where(np.cos(np.radians(self.phi_r)) < 0.0, self.theta_r, -self.theta_r)

    def measurement_dicts(self) -> list[dict[str, Any]]:
        """Every kept measurement as a report row: row, theta_i_deg, theta_r_deg, phi_r_deg (the
        session report's keys), value, stderr, in_plane."""
        se, plane = self.stderr, self.in_plane()
        return [
            {
                "row": int(self.rows[k]),
                "theta_i_deg": float(self.theta_i[k]),
                "theta_r_deg": float(self.theta_r[k]),
                "phi_r_deg": float(self.phi_r[k]),
                "value": float(self.value[k]),
                "stderr": None if se is None else float(se[k]),
                "in_plane": bool(plane[k]),
            }
            for k in range(self.n)
        ]
