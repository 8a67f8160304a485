"""The composition root: `build_rig(cfg)` turns a RootConfig into a `rig.protocols.Rig`.

This is the one module that names concrete backends; each is imported lazily, so a simulated run
never imports a hardware SDK and a hardware run never builds a scene.

- clock: the simulated `sim.clock.SimClock` when nothing in the rig is real hardware and
  `[sim] realtime = false`; `rig.clock.WallClock` with a Dynamixel stage, an OpenCV or raw-folder
  camera, or `[sim] realtime = true`. Stage and camera always share the one clock.
- stage: "sim" -> `sim.stage.build_sim_stage`, "dynamixel" -> `rig.dynamixel.DynamixelStage`,
  "replay" -> `acquisition.replay.ReplayStage`.
- camera: "sim" -> `sim.camera.SimCamera`, rendering at the stage's `true_angle()` when it has one
  (a simulated stage) and otherwise at the angle the stage reports (a Dynamixel stage with the
  simulated camera is a valid rig); "opencv" -> `rig.opencv_camera.OpenCVCamera`, "raw-folder" ->
  `rig.raw_folder.RawFolderCamera`, "replay" -> `acquisition.replay.ReplayCamera` (sharing one
  loaded session with a replay stage of the same session).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gonio.config import RootConfig
from rig.protocols import Clock, Rig

_HARDWARE_STAGES = ("dynamixel",)
_HARDWARE_CAMERAS = ("opencv", "raw-folder")


def _load(module: str, name: str) -> Any:
    return getattr(importlib.import_module(module), name)


def build_clock(cfg: RootConfig) -> Clock:
    """SimClock for an all-simulated/replayed rig unless `[sim] realtime = true`, else WallClock."""
    hardware = cfg.stage.backend in _HARDWARE_STAGES or cfg.camera.backend in _HARDWARE_CAMERAS
    if hardware or cfg.sim.realtime:
        return _load("rig.clock", "WallClock")()
    return _load("sim.clock", "SimClock")()


def build_rig(cfg: RootConfig) -> Rig:
    """The rig `cfg` describes; parts already built are closed again if a later one fails."""
    clock = build_clock(cfg)
    source = None
    stage_cfg, camera_cfg = cfg.stage, cfg.camera
    if stage_cfg.backend == "replay" or camera_cfg.backend == "replay":
        replay = importlib.import_module("acquisition.replay")
        sessions = {Path(c.session).resolve() for c in (stage_cfg, camera_cfg) if c.backend == "replay"}
        if len(sessions) == 1:
            source = replay.ReplaySource(next(iter(sessions)))
    if stage_cfg.backend == "sim":
        stage = _load("sim.stage", "build_sim_stage")(stage_cfg, clock)
    elif stage_cfg.backend == "dynamixel":
        stage = _load("rig.dynamixel", "DynamixelStage")(stage_cfg, clock)
    elif stage_cfg.backend == "replay":
        stage = _load("acquisition.replay", "ReplayStage")(stage_cfg, source)
    else:  # pragma: no cover - the config schema admits no other backend
        raise ValueError(f"stage.backend: unknown backend {stage_cfg.backend!r}")
    try:
        camera = _build_camera(cfg, stage, clock, source)
    except BaseException:
        stage.close()
        raise
    return Rig(stage=stage, camera=camera, clock=clock)


def _build_camera(cfg: RootConfig, stage: Any, clock: Clock, source: Any) -> Any:
    camera_cfg = cfg.camera
    if camera_cfg.backend == "sim":
        if cfg.scene is None:  # RootConfig already refuses this; keep the message if built by hand
            raise ValueError("camera.backend = 'sim' needs a [scene] section")
        angle_source: Callable[[], float] = getattr(stage, "true_angle", None) or stage.angle
        rig = cfg.geometry.to_geometry()
        return _load("sim.camera", "SimCamera")(cfg.scene, camera_cfg, angle_source, clock, rig)
    if camera_cfg.backend == "opencv":
        return _load("rig.opencv_camera", "OpenCVCamera")(camera_cfg)
    if camera_cfg.backend == "raw-folder":
        return _load("rig.raw_folder", "RawFolderCamera")(camera_cfg, clock)
    if camera_cfg.backend == "replay":
        return _load("acquisition.replay", "ReplayCamera")(camera_cfg, source)
    raise ValueError(f"camera.backend: unknown backend {camera_cfg.backend!r}")  # pragma: no cover


def ground_truth(cfg: RootConfig) -> dict[str, Any] | None:
    """Ground truth for the start record: the scene summary when the camera is simulated."""
    if cfg.camera.backend == "sim" and cfg.scene is not None:
        return _load("sim.config", "scene_summary")(cfg.scene)
    return None


def software() -> dict[str, str]:
    """{name, version} for the start record."""
    from gonio import __version__

    return {"name": "goniorig", "version": __version__}


def capture_config(cfg: RootConfig, out: Path, **options: Any) -> Any:
    """Build the rig of `cfg` and record a session into `out`, with ground truth and software
    version in its start record; `options` go to `acquisition.capture.capture` (resume, progress,
    handle_signals, ...). Returns its SessionResult."""
    from acquisition.capture import capture

    return capture(
        cfg, build_rig(cfg), out, ground_truth=ground_truth(cfg), software=software(), **options
    )
