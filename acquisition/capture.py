"""`capture(cfg, rig, out)`: run a plan on a rig into a new (or resumed) session folder.

    from acquisition import capture
    result = capture(cfg, rig, Path("sessions/run1"), ground_truth=..., software=...)
    result.status      # "complete" | "interrupted" | "aborted"
    result.exit_code   # 0 | 130 | 3 (the CLI's codes)

Sequence: build the plan -> ask the rig its identity, limits and speed -> dry run (any angle outside
the limits: ValueError, nothing created, nothing moved) -> create the session (start record) or,
with `resume=True`, reopen it (lock, cut a torn tail, verify checksums, append a resume record) ->
torque on -> run -> torque off, rig closed -> stop record.

Every way out is explicit:
- the plan completes: stop "complete";
- first Ctrl-C (with `handle_signals=True`) or `stop.request(...)`: the current frame is finished,
  stop "interrupted";
- second Ctrl-C / SIGTERM (KeyboardInterrupt): stop "interrupted" at once;
- a RigError (non-transient, or transient after its bounded retries): a "fault" event naming the
  kind, stop "aborted" with the fault as reason; returned, not raised (exit code 3);
- an OSError of the writer (disk full, read-only target): the session stays valid up to the last
  complete frame; an attempt is made to append stop "aborted"; the OSError is re-raised (exit 1);
- any other exception: stop "aborted" with "internal error", re-raised.
On every path the torque is switched off and the rig is closed (`capture` owns the rig).
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import secrets
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from acquisition.config import PlanConfig
from acquisition.plan import build_plan, dry_run
from acquisition.progress import NullProgress, Progress
from acquisition.resume import load_resume
from acquisition.runner import Runner, RunOutcome
from acquisition.session import SessionWriter
from acquisition.signals import StopRequest, interrupt_handler
from rig.protocols import Rig, RigError


class ResolvedConfig(Protocol):
    """What capture needs of gonio's RootConfig (acquisition never imports gonio)."""

    plan: PlanConfig

    def model_dump(self, *, mode: str = ...) -> dict[str, Any]:
        """The full configuration as plain JSON."""
        ...


EXIT_CODES = {"complete": 0, "interrupted": 130, "aborted": 3}


@dataclass
class SessionResult:
    """The outcome of `capture`."""

    path: Path
    session_id: str
    status: str
    reason: str
    frames_planned: int
    frames_written: int
    frames_verified: int = 0
    rejected: list[dict[str, Any]] = field(default_factory=list)
    retries: int = 0
    wall_s: float = 0.0
    rig_s: float = 0.0
    fault_kind: str | None = None

    @property
    def exit_code(self) -> int:
        """0 complete, 130 interrupted, 3 aborted."""
        return EXIT_CODES.get(self.status, 3)


def utc_now() -> str:
    """ISO 8601 UTC timestamp with seconds."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def new_session_id() -> str:
    """A sortable unique id: UTC time plus 6 random hex digits."""
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ") + "-" + secrets.token_hex(3)


def default_software() -> dict[str, str]:
    """{name, version} of the installed distribution."""
    try:
        version = importlib.metadata.version("goniorig")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    return {"name": "goniorig", "version": version}


def _identity(part: Any, what: str) -> dict[str, Any]:
    ident = part.identity()
    if not isinstance(ident, dict):
        raise RigError(f"{what}.identity() returned {type(ident).__name__}, not a dict", kind="identity")
    return ident


def capture(
    cfg: ResolvedConfig,
    rig: Rig,
    out: str | Path,
    resume: bool = False,
    *,
    ground_truth: dict[str, Any] | None = None,
    software: dict[str, str] | None = None,
    progress: Progress | None = None,
    handle_signals: bool = False,
    stop: StopRequest | None = None,
    writer_cls: type[SessionWriter] = SessionWriter,
) -> SessionResult:
    """Run `cfg.plan` on `rig` into the session folder `out` (see the module docstring).

    `resume=True` continues the session at `out` (its planned steps must equal `cfg.plan`'s; the
    [scene] must be unchanged); `ground_truth` (simulated scenes) and `software` ({name, version})
    go into the start record. `writer_cls` lets fault-injection tests substitute a writer.
    `handle_signals=True` installs the two-stage Ctrl-C handler (acquisition.signals) for the whole
    call, cleanup included (main thread only).
    """
    out = Path(out)
    progress = progress or NullProgress()
    stop = stop or StopRequest()
    guard = (
        interrupt_handler(stop, lambda text: progress.message("info", text))
        if handle_signals
        else contextlib.nullcontext(stop)
    )
    with guard:
        return _capture(cfg, rig, out, resume, ground_truth, software, progress, stop, writer_cls)


def _capture(
    cfg: ResolvedConfig,
    rig: Rig,
    out: Path,
    resume: bool,
    ground_truth: dict[str, Any] | None,
    software: dict[str, str] | None,
    progress: Progress,
    stop: StopRequest,
    writer_cls: type[SessionWriter],
) -> SessionResult:
    plan_cfg = cfg.plan
    t_wall = time.perf_counter()
    writer: SessionWriter | None = None
    result: SessionResult | None = None
    try:
        steps = build_plan(plan_cfg)
        stage_id = _identity(rig.stage, "stage")
        camera_id = _identity(rig.camera, "camera")
        limits = tuple(float(x) for x in rig.stage.limits())
        speed = float(rig.stage.max_speed_deg_s())
        summary = dry_run(
            steps, (limits[0], limits[1]), speed, plan_cfg,
            has_light_control=callable(getattr(rig.camera, "set_light", None)),
            has_target_control=callable(getattr(rig.camera, "set_target", None)),
        )
        if not summary.ok:
            more = f" (and {len(summary.problems) - 1} more)" if len(summary.problems) > 1 else ""
            raise ValueError(summary.problems[0] + more)
        config_json = cfg.model_dump(mode="json")
        done: set[tuple[int, int]] = set()
        rejected: list[dict[str, Any]] = []
        if resume:
            writer, reopened = writer_cls.open_existing(out, fsync=plan_cfg.fsync)
            try:
                state = load_resume(out, steps, config_json.get("scene"), check_scene=True)
            except BaseException:
                writer.close()
                raise
            session_id = state.data.session_id
            done, rejected = state.done, state.rejected
            if not state.missing and state.data.status == "complete":
                writer.close()
                writer = None
                return SessionResult(
                    out, session_id, "complete", "already complete: nothing to capture",
                    len(steps), 0, len(done), rejected,
                )
            writer.resume(
                rig.clock.now(), verified=len(done), rejected=rejected, created=utc_now(),
                torn_tail_bytes=reopened.torn_tail_bytes, removed_temp=list(reopened.removed_temp),
                previous_status=state.data.status, config=config_json,
                rig={"stage": stage_id, "camera": camera_id},
            )
        else:
            session_id = new_session_id()
            start = {
                "type": "start",
                "session_id": session_id,
                "created": utc_now(),
                "software": software or default_software(),
                "config": config_json,
                "rig": {"stage": stage_id, "camera": camera_id, "clock": type(rig.clock).__name__},
                "steps": [s.to_record() for s in steps],
                "plan_summary": {
                    "visits": summary.visits,
                    "frames": summary.frames,
                    "travel_deg": summary.travel_deg,
                    "estimated_s": summary.estimated_s,
                },
                "ground_truth": ground_truth,
            }
            writer = writer_cls.create(out, start, fsync=plan_cfg.fsync)
        runner = Runner(rig, plan_cfg, writer, progress, stop)
        if resume:
            scale = {s.key: s.exposure_scale for s in steps}  # a bracket's base = exposure / scale
            runner.recorded_exposures = {
                f.step: (f.exposure_s / scale.get(f.key, 1.0), f.gain)
                for f in state.data.frames
                if f.key in done
            }
            runner.recorded_frames = {f.key: (f.path, f.meta) for f in state.data.frames if f.key in done}
        t_rig = rig.clock.now()
        result = SessionResult(out, session_id, "aborted", "", len(steps), 0, len(done), rejected)
        outcome = _run(runner, steps, done, stop, result)
        result.rig_s = rig.clock.now() - t_rig
        result.status, result.reason = outcome.status, outcome.reason
        result.frames_written, result.retries = outcome.frames_written, outcome.retries
        stop.cleaning = True
        _shutdown(rig, runner)
        writer.stop(result.status, result.reason, rig.clock.now())
        result.wall_s = time.perf_counter() - t_wall
        progress.close(result.status, result.reason)
        return result
    except BaseException as exc:
        stop.cleaning = True
        if writer is not None:
            _abort(rig, writer, exc, result)
        raise
    finally:
        stop.cleaning = True
        try:
            rig.close()
        except Exception:  # noqa: BLE001 - closing twice or on a vanished port must not mask the outcome
            pass
        if writer is not None:
            writer.close()


def _run(
    runner: Runner,
    steps: list[Any],
    done: set[tuple[int, int]],
    stop: StopRequest,
    result: SessionResult,
) -> RunOutcome:
    """The run itself, with the fault and interrupt paths turned into outcomes."""
    rig = runner.rig
    try:
        runner.call("torque on", lambda: rig.stage.enable(True))
        return runner.run(steps, done)
    except RigError as exc:
        stop.cleaning = True
        result.fault_kind = exc.kind
        runner.event("fault", exc.kind, str(exc), transient=exc.transient)
        return RunOutcome("aborted", f"{exc.kind}: {exc}", runner.writer.frames_written, runner.retries)
    except KeyboardInterrupt as exc:
        stop.cleaning = True
        reason = stop.reason or str(exc) or "KeyboardInterrupt: stopped at once"
        return RunOutcome("interrupted", reason, runner.writer.frames_written, runner.retries)


def _shutdown(rig: Rig, runner: Runner) -> None:
    """Torque off (recording a failure as a fault event), then close the rig."""
    try:
        rig.stage.enable(False)
    except RigError as exc:
        runner.event("fault", exc.kind, f"torque off failed: {exc}")
    except Exception as exc:  # noqa: BLE001 - record, then still close
        runner.event("fault", "torque-off", f"torque off failed: {exc!r}")
    try:
        rig.close()
    except RigError as exc:
        runner.event("warning", exc.kind, f"closing the rig failed: {exc}")


def _abort(rig: Rig, writer: SessionWriter, exc: BaseException, result: SessionResult | None) -> None:
    """An unexpected way out (I/O error, bug): torque off, close, try to append stop "aborted"."""
    try:
        rig.stage.enable(False)
    except Exception:  # noqa: BLE001 - best effort on the way out
        pass
    try:
        rig.close()
    except Exception:  # noqa: BLE001
        pass
    if isinstance(exc, OSError):
        reason = f"I/O error: {exc}"
    elif isinstance(exc, KeyboardInterrupt):
        status, reason = "interrupted", "interrupted while shutting down"
    else:
        reason = f"internal error: {type(exc).__name__}: {exc}"
    status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "aborted"
    try:
        writer.stop(status, reason, rig.clock.now())
    except BaseException:  # noqa: BLE001 - the disk may be full or read-only: the manifest stays valid
        pass
