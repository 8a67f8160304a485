"""The response's error of the lamp drift read from the white standard (propagate.white_drift_stderr)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from analysis.radiometry.propagate import white_drift_stderr


def _visit(step: int, kind: str, t: float | None) -> SimpleNamespace:
    return SimpleNamespace(step=step, kind=kind, t=t)


def test_the_first_and_last_white_visits_carry_the_members_difference():
    first = np.array([0.001, -0.002, 0.0, 0.003, -0.001, 0.002, 0.0, -0.001])
    last = first + np.array([0.002, 0.0, -0.001, 0.001, 0.0, 0.003, -0.002, 0.001])
    visits = [_visit(3, "white", 200.0), _visit(1, "light", 20.0), _visit(0, "white", 10.0),
              _visit(2, "white", 100.0)]
    devs = {0: first, 2: first + 0.5, 3: last, 1: first + 9.0}  # the middle visit and lights ignored
    e = last - first
    expected = 1.6 * np.std(e, ddof=1) / math.sqrt(e.size)
    assert white_drift_stderr(visits, devs, 1.6) == pytest.approx(expected, rel=1e-12)


def test_a_shared_deviation_cancels_and_one_visit_gives_none():
    d = np.array([0.001, -0.002, 0.003, 0.0])
    visits = [_visit(0, "white", 10.0), _visit(5, "white", 300.0)]
    assert white_drift_stderr(visits, {0: d, 5: d.copy()}, 2.0) == 0.0
    assert white_drift_stderr(visits[:1], {0: d}, 2.0) is None
    untimed = [_visit(0, "white", None), _visit(5, "white", 300.0)]
    assert white_drift_stderr(untimed, {0: d, 5: d}, 2.0) is None
