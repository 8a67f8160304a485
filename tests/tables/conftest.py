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
