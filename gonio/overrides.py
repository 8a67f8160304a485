"""`--set dotted.key=value` overrides and the one-line `ConfigError`, without the config schemas.

`gonio.config` re-exports all of it; a command that only edits a recorded config (`gonio analyze`
changes analysis.* keys of a session's) imports this module and not the rig/scene/acquisition
schemas that `gonio.config.RootConfig` assembles (pydantic models built at import, ~35 ms).
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable
from typing import Any


class ConfigError(ValueError):
    """A configuration problem, already phrased as one line: `file: key: reason`."""

    def __init__(self, message: str) -> None:
        """Keep the message on one line: control characters (newlines in keys or values) escaped."""
        super().__init__(one_line(str(message)))


def one_line(text: str) -> str:
    """`text` with every non-printable character (newline, tab, NUL, ...) shown as its escape."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split 'a.b.c=value' into (['a','b','c'], value parsed as TOML, or the raw string)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected dotted.key=value")
    key, raw = text.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".")]
    if not all(parts):
        raise ConfigError(f"--set {text}: empty key segment")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of `data` with every `--set` override applied (creating tables as needed)."""
    out = _deep_copy(data)
    for text in overrides:
        set_key(out, *parse_override(text))
    return out


def set_key(data: dict[str, Any], parts: list[str], value: Any) -> None:
    """Set data[parts[0]][parts[1]]... = value in place, creating (or replacing) tables on the way."""
    node = data
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[parts[-1]] = value


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}
