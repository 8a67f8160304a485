"""Stopping a map fitted in the background: `gonio analyze --map` sets a threading.Event when the
window analysis beside the map fails (an error, Ctrl-C), and the map checks it between its stages,
before each strip of pixels and before each file (`roughness_map`, `output`)."""

from __future__ import annotations

import threading


class MapStopped(Exception):
    """The map was stopped (its `stop` event set): its caller has failed."""


def check_stop(stop: threading.Event | None) -> None:
    """Raise MapStopped when stop is set (None: never)."""
    if stop is not None and stop.is_set():
        raise MapStopped("the map was stopped")
