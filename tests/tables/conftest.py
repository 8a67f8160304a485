"""Shared helpers for the table tests: the CUReT folder (skip where it is absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

CURET = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "curet"


@pytest.fixture
def curet_dir() -> Path:
    if not (CURET / "abrdf.dat").exists() or not (CURET / "table.txt").exists():
        pytest.skip(f"CUReT data not found: {CURET}")
    return CURET


@pytest.fixture(scope="session")
def capture_scene_for_batch():
    """capture_scene(config, out, overrides) -> a complete simulated session (gonio.backends)."""
    repo = Path(__file__).resolve().parents[2]

    def capture(config: str, out: Path, overrides: list[str]) -> Path:
        from gonio.backends import capture_config
        from gonio.config import load_config

        result = capture_config(load_config(repo / "configs" / config, overrides), out)
        assert result.status == "complete", result.reason
        return out

    return capture
