"""What `analysis.pipeline.analyze` returns: plain data, written out separately by
`analysis.report.write_report` (report.json, report.html).

`AnalysisResult` holds every stage's output: the visits (per stage stop, with thumbnails), the
measurements (per commanded angle, normalised, with their theta_i, theta_r, phi_r in degrees), the
fits (`analysis.fitting.FitResult`), the AIC ranking, drift, sample outline, geometry, warnings and
the inputs the report restates (config, session info, ground truth, an optional roughness map).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.config import AnalysisConfig
from analysis.frames import FrameRecord
from analysis.models.geometry import COLOCATED, RigGeometry
from analysis.normalise import Drift
from analysis.window import SampleOutline, Window

if TYPE_CHECKING:
    from analysis.fitting import FitResult


@dataclass
class Visit:
    """One stop of the stage (a step): its frames' combined statistics and a thumbnail."""

    step: int
    angle_deg: float
    measured_deg: float
    kind: str
    sweep: str
    t: float | None
    frames: int
    mean: float
    stderr: float
    stats: Any
    window: Window
    thumb: np.ndarray | None = None
    thumb_mask: np.ndarray | None = None


@dataclass
class Measurement:
    """One commanded angle after drift correction, combination and normalisation."""

    angle_deg: float
    measured_deg: float
    radiance: float
    radiance_stderr: float
    normalized: float
    stderr: float
    stderr_with_reference: float
    pixels: int
    frames: int
    valid: bool
    reason: str
    saturated_fraction: float
    black_fraction: float
    window_source: str
    window_bbox: tuple[int, int, int, int]
    window_note: str
    visits: int
    drift_factor: float = 1.0
    theta_i: float = 0.0
    theta_r: float = 0.0
    phi_r: float = 180.0


@dataclass
class AnalysisResult:
    """Everything one analysis found (module docstring); nothing is written to disk."""

    config: AnalysisConfig
    session_info: Mapping[str, Any]
    ground_truth: Mapping[str, Any] | None
    visits: list[Visit]
    measurements: list[Measurement]
    fits: dict[str, FitResult]
    ranking: list[tuple[str, float, float]]
    best_model: str | None
    drift: Drift
    outline: SampleOutline | None
    warnings: list[str] = field(default_factory=list)
    geometry: RigGeometry = COLOCATED
    roughness_map: Mapping[str, Any] | None = None
    records: list[FrameRecord] = field(default_factory=list)  # the frames analysed (plain data)
    response_propagation: dict[str, Any] | None = None  # analysis.radiometry.propagate (eqs. P1-P3)
    seconds: float = 0.0
