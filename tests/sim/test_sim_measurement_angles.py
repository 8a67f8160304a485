"""The simulator renders with the analysis' measurement angles (one implementation)."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.models import RigGeometry, measurement_angles
from sim.config import SceneConfig
from sim.scene import frame_geometry


@pytest.mark.parametrize(
    ("rig", "alpha"), [("colocated", 0.0), ("bistatic", 22.5), ("bistatic", 60.0), ("normal", 0.0)]
)
def test_frame_geometry_uses_measurement_angles(rig: str, alpha: float) -> None:
    scene = SceneConfig()
    stage = np.arange(0.0, 91.0, 5.0)
    ti, tr, phi = measurement_angles(rig, alpha, stage)
    for k, theta in enumerate(stage):
        g = frame_geometry(scene, float(theta), RigGeometry(rig, alpha))
        assert (g.theta_i, g.theta_r, g.phi_r) == (ti[k], tr[k], phi[k])
