"""From a session's plain frame records to a roughness map (used by `gonio analyze --map`).

Light frames of the forward sweep are grouped by step, decoded and averaged per angle with
`analysis.frames` (dark rate subtracted when the session holds dark frames; RAW frames are read
as CFA data without demosaicing), their clip masks (saturated or at the ADC floor) are passed on,
and `roughness_map` fits every pixel. The angle of a group is the mean measured angle of its
frames (the commanded one where none was measured). Reference frames (drift checks) and the return
sweep are not used: the map needs one frame per angle. `[analysis].fixed_params.n`, when set,
holds n fixed in the map too (the fit of m is then closed form). The session's geometry gives each
angle its (θi, θr, φr), as for the window fit.

`start_map_records` (`gonio analyze --map`) decodes the frames on a pool of one thread per core
(OpenCV's decoders release the GIL), with the compiled kernels loaded on a background thread
meanwhile where the solver needs them (built there by an installation's first command), and
returns while the map is fitted in a background thread, so that the window analysis runs beside
it on the decoded frames.
"""

from __future__ import annotations

import os
import threading
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from analysis.frames import FrameRecord, LinearFrame, average_frames, dark_rate_image, load_frame
from analysis.maps.design import BK_MODELS
from analysis.maps.roughness_map import MapResult, roughness_map
from analysis.models.geometry import RigGeometry


def map_frames(
    records: Sequence[FrameRecord], cfg: Any, decoded: dict[str, LinearFrame] | None = None
) -> tuple[list[tuple[float, np.ndarray]], list[np.ndarray]]:
    """(angle_deg, radiance) per angle and the clip mask of each, from the session's records.

    cfg: an analysis.config.AnalysisConfig (its response curve decodes 8-bit frames); decoded: a
    dict that receives every decoded frame by str(record.path), for the window analysis to use
    instead of decoding the files again (`analysis.pipeline.measure_visits`)."""

    darks = [r for r in records if r.kind == "dark"]
    lights = [r for r in records if r.kind == "light"]
    forward = [r for r in lights if r.sweep == "forward"] or lights
    if not forward:
        raise ValueError("--map: the session holds no light frames")
    groups: dict[int, list[FrameRecord]] = {}
    for r in forward:
        groups.setdefault(r.step, []).append(r)
    gamma, lut = getattr(cfg, "gamma", 2.2), getattr(cfg, "response_lut", None)
    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="map-decode")
    try:
        # every file submitted at once, in the order used (darks first), consumed in that order;
        # each future is dropped at its file's last use (only `decoded` keeps the frames then)
        pending = {str(r.path): pool.submit(load_frame, r, cfg.response, gamma, lut) for r in darks + forward}
        uses = Counter(str(r.path) for r in darks + forward)

        def load(rs: Sequence[FrameRecord]) -> list[Any]:
            out = []
            for r in rs:
                key = str(r.path)
                uses[key] -= 1
                frame = (pending.pop(key) if uses[key] == 0 else pending[key]).result()
                if decoded is not None:
                    decoded[str(r.path)] = frame
                out.append(frame)
            return out

        dark = dark_rate_image(load(darks)) if darks else None
        frames: list[tuple[float, np.ndarray]] = []
        masks: list[np.ndarray] = []
        for step in sorted(groups):
            g = groups[step]
            avg = average_frames(load(g), dark)
            frames.append((float(np.mean([r.angle for r in g])), avg.radiance))
            masks.append(avg.saturated | avg.black)
    except BaseException:  # a bad frame or Ctrl-C: reported now, the queued decodes cancelled
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return frames, masks


def _warm_kernels() -> None:
    """Load the compiled kernels (`analysis.maps.kernels_compiled`: ~50 ms once they are built; the
    first command of an installation builds them here, beside the decoding). Where they fall back
    to numba's JIT, run one on a single pixel: the first call of a numba kernel in a process
    initialises its code generator (~0.35 s), the import ~0.3 s. Any failure is left to the solver,
    whose own call raises it where it is reported (one line, not a thread's traceback)."""
    try:
        from analysis.maps.kernels_compiled import kernels

        compiled = kernels()
        if not compiled.compiled:
            one = np.ones((1, 1))
            compiled.entry_weights(
                one, one, 0.0, 1.0, 0.0, np.empty((1, 1)), np.empty((1, 1)), np.empty((1, 1))
            )
    except Exception:  # noqa: BLE001 (the solver reports it)
        pass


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
    return _fit_map(map_frames(records, cfg, decoded), cfg, model, block, scheduler, out_dir, geometry)


def start_map_records(
    records: Sequence[FrameRecord],
    cfg: Any,
    model: str,
    block: int = 1,
    scheduler: str | None = None,
    out_dir: Path | None = None,
    geometry: RigGeometry | None = None,
    decoded: dict[str, LinearFrame] | None = None,
    stop: threading.Event | None = None,
) -> Future[MapResult]:
    """`map_records` in two parts (module docstring): decodes the frames here (into `decoded`:
    complete when this returns; a ValueError of the frames is raised here), then returns the
    future of the map, fitted in a background thread (its ValueError comes out of `.result()`).
    stop: a caller that fails sets it and waits for the future, which then ends within about one
    strip of the fit (or a stage of `roughness_map`, or the rest of the kernels' loading, whichever
    is longer; an installation's first command: their build) with `analysis.maps.stop.MapStopped`,
    having written no file after the stop."""
    fixed = dict(getattr(cfg, "fixed_params", {}) or {})
    local = scheduler in (None, "threads", "sync", "synchronous", "single-threaded")
    warm = None
    if local and model in BK_MODELS and "n" not in fixed:  # the n-free solver's compiled kernels
        # not a daemon: the interpreter never finalises mid-compile (a fast failure of the frames
        # exits after the rest of the loading: ~50 ms, or the first build of an installation)
        warm = threading.Thread(target=_warm_kernels, name="map-numba")
        warm.start()
    decoded_frames = map_frames(records, cfg, decoded)

    def fit() -> MapResult:
        try:
            return _fit_map(decoded_frames, cfg, model, block, scheduler, out_dir, geometry, stop)
        finally:  # a stopped map ends after the warm-up too (long done when a fit ends normally)
            if warm is not None:
                warm.join()

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="map")
    try:
        return pool.submit(fit)
    finally:
        pool.shutdown(wait=False)


def _fit_map(
    decoded_frames: tuple[list[tuple[float, np.ndarray]], list[np.ndarray]],
    cfg: Any,
    model: str,
    block: int,
    scheduler: str | None,
    out_dir: Path | None,
    geometry: RigGeometry | None,
    stop: threading.Event | None = None,
) -> MapResult:
    """roughness_map of map_frames' output with the configuration's margin and fixed n."""
    frames, masks = decoded_frames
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
        stop=stop,
    )
