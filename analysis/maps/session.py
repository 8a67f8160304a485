"""From a session's plain frame records to a roughness map (used by `gonio analyze --map`).

Light frames of the forward sweep are grouped by step, decoded and averaged per angle with
`analysis.frames` (dark rate subtracted when the session holds dark frames; RAW frames are read
as CFA data without demosaicing), their clip masks (saturated or at the ADC floor) are passed on,
and `roughness_map` fits every pixel. The angle of a group is the mean measured angle of its
frames (the commanded one where none was measured). Reference frames (drift checks) and the return
sweep are not used: the map needs one frame per angle. `[analysis].fixed_params.n`, when set,
holds n fixed in the map too (the fit of m is then closed form). The session's geometry gives each
angle its (θi, θr, φr), as for the window fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from analysis.frames import FrameRecord, LinearFrame, average_frames, dark_rate_image, load_frame
from analysis.maps.roughness_map import MapResult, roughness_map
from analysis.models.geometry import RigGeometry


def map_frames(
    records: Sequence[FrameRecord], cfg: Any, decoded: dict[str, LinearFrame] | None = None
) -> tuple[list[tuple[float, np.ndarray]], list[np.ndarray]]:
    """(angle_deg, radiance) per angle and the clip mask of each, from the session's records.

    cfg: an analysis.config.AnalysisConfig (its response curve decodes 8-bit frames); decoded: a
    dict that receives every decoded frame by str(record.path), for the window analysis to use
    instead of decoding the files again (`analysis.pipeline.measure_visits`)."""

    def load(rs: Sequence[FrameRecord]) -> list[Any]:
        out = []
        gamma, lut = getattr(cfg, "gamma", 2.2), getattr(cfg, "response_lut", None)
        for r in rs:
            frame = load_frame(r, cfg.response, gamma, lut)
            if decoded is not None:
                decoded[str(r.path)] = frame
            out.append(frame)
        return out

    darks = [r for r in records if r.kind == "dark"]
    lights = [r for r in records if r.kind == "light"]
    forward = [r for r in lights if r.sweep == "forward"] or lights
    if not forward:
        raise ValueError("--map: the session holds no light frames")
    dark = dark_rate_image(load(darks)) if darks else None
    groups: dict[int, list[FrameRecord]] = {}
    for r in forward:
        groups.setdefault(r.step, []).append(r)
    frames: list[tuple[float, np.ndarray]] = []
    masks: list[np.ndarray] = []
    for step in sorted(groups):
        g = groups[step]
        avg = average_frames(load(g), dark)
        frames.append((float(np.mean([r.angle for r in g])), avg.radiance))
        masks.append(avg.saturated | avg.black)
    return frames, masks


def map_records(
    records: Sequence[FrameRecord],
    cfg: Any,
    model: str,
    block: int = 1,
    scheduler: str | None = None,
    out_dir: Path | None = None,
    geometry: RigGeometry | None = None,
    decoded: dict[str, LinearFrame] | None = None,
) -> MapResult:
    """The roughness map of a session (module docstring); outputs go into out_dir. geometry: the
    session's rig (`gonio.commands.analyze.session_geometry`; None: co-located), the same the
    window fit uses. decoded: receives the decoded frames (`map_frames`)."""
    frames, masks = map_frames(records, cfg, decoded)
    margin = float(getattr(getattr(cfg, "window", None), "margin_px", 2))
    fixed = dict(getattr(cfg, "fixed_params", {}) or {})
    fixed_n = float(fixed["n"]) if "n" in fixed else None
    return roughness_map(
        frames,
        model,
        block,
        scheduler,
        out_dir,
        masks=masks,
        margin_px=min(margin, 4.0),
        geometry=geometry,
        fixed_n=fixed_n,
    )
