"""The response curve's error of what the white standard measures: the lamp drift
(propagate.white_drift_stderr) and each reflectance factor (propagate.white_factor_stderr)."""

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


def test_each_factor_carries_its_angle_against_the_white_visits():
    from analysis.radiometry.propagate import white_factor_stderr

    rng = np.random.default_rng(3)
    w1, w2, a0, a5 = (rng.normal(0.0, 1e-3, 8) for _ in range(4))
    visits = [_visit(0, "white", 1.0), _visit(1, "light", 2.0), _visit(2, "light", 3.0),
              _visit(3, "white", 4.0)]
    visits[1].angle_deg, visits[2].angle_deg = 0.0, 5.0
    rows = [SimpleNamespace(angle_deg=0.0, valid=True), SimpleNamespace(angle_deg=5.0, valid=True),
            SimpleNamespace(angle_deg=10.0, valid=True), SimpleNamespace(angle_deg=5.0, valid=False)]
    got = white_factor_stderr(rows, visits, {0: w1, 1: a0, 2: a5, 3: w2}, 1.6)
    white = (w1 + w2) / 2.0
    for u, d in zip(got[:2], (a0, a5), strict=True):
        assert u == pytest.approx(1.6 * np.std(d - white, ddof=1) / math.sqrt(8), rel=1e-12)
    assert got[2] is None and got[3] is None  # no visit at 10 deg; an invalid row
    assert white_factor_stderr(rows, visits[1:3], {1: a0, 2: a5}, 1.6) == [None] * 4  # no white
