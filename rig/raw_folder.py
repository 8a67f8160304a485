"""A tethered camera (DSLR, phone) that writes RAW files into a folder.

capture(): remember the files already there, run the optional trigger command (argument list
from shlex, no shell, a leading "~/" of an argument expanded, bounded by trigger_timeout_s), then
wait up to timeout_s for the newest file matching `pattern` that was not there before and whose
size stayed the same for settle_s (so a file still being written is never taken). The file is
decoded with `rig.raw_decode` (no demosaicing) and validated; a damaged file is
RigError(kind="invalid-frame", transient=True), so the runner captures again. The Frame's payload
is the RAW file's bytes (suffix: its extension), pixels the CFA mosaic.

The frame's exposure_s is the file's EXIF ExposureTime when it has one (meta "exposure_source":
"exif"), else the configured value ("config"); the EXIF ISO is recorded as meta "iso".

Timeouts follow the exposure: a file is awaited for exposure_s + timeout_s and the trigger command
is given exposure_s + trigger_timeout_s (a 5 s exposure never times out at the default 10 s),
where exposure_s is the one `configure` set (the camera exposes before it writes anything).

flush() marks every file present as seen, so a file that arrives late from before a move is never
taken for the frame after it.
"""

from __future__ import annotations

import os
import shlex
import subprocess
from pathlib import Path
from typing import Any

from rig.config import RawFolderCameraConfig
from rig.protocols import Clock, Frame, RigError
from rig.raw_decode import InvalidRawError, decode_raw, exif_exposure  # validated: analysis.raw_validate


class RawFolderCamera:
    """Camera protocol over a folder that a tethered camera fills with RAW files."""

    def __init__(self, cfg: RawFolderCameraConfig, clock: Clock) -> None:
        self.cfg = cfg
        self._clock = clock
        self.folder = Path(cfg.folder).expanduser()
        if not self.folder.is_dir():
            raise RigError(f"camera: raw folder {self.folder} does not exist", kind="camera-open")
        argv = shlex.split(cfg.trigger_command) if cfg.trigger_command else None
        # no shell runs the command, so expand a leading "~/" here as a shell would
        self._argv = [os.path.expanduser(a) if a.startswith("~/") else a for a in argv] if argv else None
        self._exposure_s = cfg.exposure_s
        self._gain = cfg.gain
        self._seen: dict[str, tuple[int, int]] = {}
        self._closed = False
        self.last_file: Path | None = None
        self._mark_seen()

    # ------------------------------------------------------------------ folder state

    def _scan(self) -> dict[str, tuple[int, int]]:
        """{name: (mtime_ns, size)} of the files matching the pattern (ignoring hidden/temp files)."""
        out: dict[str, tuple[int, int]] = {}
        try:
            entries = list(self.folder.glob(self.cfg.pattern))
        except OSError as exc:
            raise RigError(f"camera: cannot list {self.folder}: {exc}", kind="camera-open") from None
        for path in entries:
            if path.name.startswith("."):
                continue
            try:
                st = path.stat()
            except OSError:  # vanished between listing and stat
                continue
            if path.is_file():
                out[path.name] = (st.st_mtime_ns, st.st_size)
        return out

    def _mark_seen(self) -> None:
        self._seen = self._scan()

    def _new_files(self) -> dict[str, tuple[int, int]]:
        now = self._scan()
        return {n: s for n, s in now.items() if self._seen.get(n) != s}

    # ------------------------------------------------------------------ Camera protocol

    def configure(self, exposure_s: float, gain: float) -> None:
        """Record exposure and gain (set on the camera itself or by the trigger command).

        The exposure recorded with a frame is the file's EXIF ExposureTime when it has one.
        """
        if not exposure_s > 0:
            raise ValueError(f"camera: exposure_s must be positive (got {exposure_s})")
        if not gain > 0:
            raise ValueError(f"camera: gain must be positive (got {gain})")
        self._exposure_s = float(exposure_s)
        self._gain = float(gain)

    def flush(self) -> None:
        """Treat every file now in the folder as stale."""
        self._check_open()
        self._mark_seen()

    def capture(self) -> Frame:
        """Trigger, wait for the newest complete new file, decode and validate it."""
        self._check_open()
        self._mark_seen()
        self._trigger()
        path = self._wait_for_file()
        try:
            payload = path.read_bytes()
        except OSError as exc:
            raise RigError(
                f"camera: cannot read {path}: {exc}", kind="dropped-frame", transient=True
            ) from None
        try:
            image = decode_raw(payload, path.name)
        except InvalidRawError as exc:
            raise RigError(f"camera: {exc}", kind="invalid-frame", transient=True) from None
        self.last_file = path
        exif_s, iso = exif_exposure(payload)
        meta: dict[str, Any] = {
            "pixel_format": "raw",
            "black_level": list(image.black_level),
            "white_level": image.white_level,
            "cfa_pattern": image.cfa_pattern,
            "raw_pattern": image.raw_pattern.tolist(),
            "color_desc": image.color_desc,
            "exposure_s": exif_s if exif_s is not None else self._exposure_s,
            "exposure_source": "exif" if exif_s is not None else "config",
            "iso": iso,
            "gain": self._gain,
            "source_file": path.name,
            "width": int(image.cfa.shape[1]),
            "height": int(image.cfa.shape[0]),
        }
        return Frame(payload=payload, suffix=path.suffix.lower() or ".raw", pixels=image.cfa, meta=meta)

    def identity(self) -> dict[str, Any]:
        """Folder, pattern and trigger command."""
        return {
            "backend": "raw-folder",
            "folder": str(self.folder),
            "pattern": self.cfg.pattern,
            "trigger_command": self.cfg.trigger_command,
        }

    def close(self) -> None:
        """Nothing to release; safe to call twice."""
        self._closed = True

    # ------------------------------------------------------------------ internals

    def _check_open(self) -> None:
        if self._closed:
            raise RigError("camera: raw-folder camera is closed", kind="closed")

    def _trigger_timeout_s(self) -> float:
        return self._exposure_s + self.cfg.trigger_timeout_s

    def _trigger(self) -> None:
        if self._argv is None:
            return
        try:
            done = subprocess.run(
                self._argv, capture_output=True, timeout=self._trigger_timeout_s(), check=False, shell=False
            )
        except FileNotFoundError:
            raise RigError(
                f"camera: trigger command not found: {self._argv[0]}", kind="trigger-failed"
            ) from None
        except subprocess.TimeoutExpired:
            raise RigError(
                f"camera: trigger command timed out after {self._trigger_timeout_s():g} s (exposure "
                f"{self._exposure_s:g} s + camera.trigger_timeout_s {self.cfg.trigger_timeout_s:g} s)",
                kind="trigger-failed",
                transient=True,
            ) from None
        except OSError as exc:
            raise RigError(f"camera: trigger command failed to start: {exc}", kind="trigger-failed") from None
        if done.returncode != 0:
            tail = done.stderr.decode("utf-8", "replace").strip().splitlines()[-1:] or [""]
            raise RigError(
                f"camera: trigger command exited with {done.returncode}: {tail[0]}",
                kind="trigger-failed",
                transient=True,
            )

    def _wait_for_file(self) -> Path:
        clock, cfg = self._clock, self.cfg
        wait_s = self._exposure_s + cfg.timeout_s  # the camera exposes before it writes
        deadline = clock.now() + wait_s
        stable_since: dict[str, tuple[tuple[int, int], float]] = {}
        while True:
            now = clock.now()
            fresh = self._new_files()
            for name, state in fresh.items():
                if name not in stable_since or stable_since[name][0] != state:
                    stable_since[name] = (state, now)
            complete = [
                n
                for n, (state, t0) in stable_since.items()
                if n in fresh and state[1] > 0 and now - t0 >= cfg.settle_s
            ]
            if complete:
                newest = max(complete, key=lambda n: (fresh[n][0], n))
                return self.folder / newest
            if now >= deadline:
                what = "a complete new file" if fresh else "a new file"
                raise RigError(
                    f"camera: no {what} matching {cfg.pattern!r} in {self.folder} within {wait_s:g} s "
                    f"(exposure {self._exposure_s:g} s + camera.timeout_s {cfg.timeout_s:g} s)",
                    kind="dropped-frame",
                    transient=True,
                )
            clock.sleep(min(cfg.poll_s, max(0.0, deadline - now)) or cfg.poll_s)
