"""`gonio.cli.blas_on_calling_thread`: OpenBLAS on the calling thread in a fresh `gonio` process,
unless the environment chose otherwise (checked in fresh interpreters: the setting only acts
before numpy's first import)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PROBE = """
import os, sys
sys.path.insert(0, sys.argv[1])
if sys.argv[2] == "numpy-first":
    import numpy  # noqa: F401
from gonio.cli import blas_on_calling_thread
blas_on_calling_thread()
print(os.environ.get("OPENBLAS_NUM_THREADS", "unset"))
"""


def _probe(mode: str, env_value: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if env_value is not None:
        env["OPENBLAS_NUM_THREADS"] = env_value
    out = subprocess.run([sys.executable, "-c", PROBE, str(ROOT), mode], env=env, capture_output=True,
                         text=True, check=True, timeout=120)
    return out.stdout.strip()


def test_fresh_process_gets_one_blas_thread() -> None:
    assert _probe("fresh", None) == "1"


def test_the_users_setting_wins() -> None:
    assert _probe("fresh", "3") == "3"


def test_no_setting_once_numpy_is_imported() -> None:
    # too late to act: the environment is left as it was (no claim the setting cannot keep)
    assert _probe("numpy-first", None) == "unset"
