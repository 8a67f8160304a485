"""`evaluate`: it remembers small checked geometries only and never skips a check on new angles;
combined models at their divergence."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.models import registry
from analysis.models.registry import evaluate


def test_small_geometries_are_remembered_large_ones_are_not():
    registry._BOUND_CACHE.clear()
    small = np.linspace(0.0, 85.0, 18)
    a = evaluate("vh-rough", small, slope=0.4)
    assert len(registry._BOUND_CACHE) == 1
    assert np.array_equal(evaluate("vh-rough", small, slope=0.4), a)
    assert len(registry._BOUND_CACHE) == 1
    large = np.linspace(0.0, 85.0, registry._BOUND_CACHE_MAX_POINTS + 1)
    b = evaluate("vh-rough", large, slope=0.4)
    assert len(registry._BOUND_CACHE) == 1 and b.shape == large.shape
    for k in range(registry._BOUND_CACHE_SIZE + 5):  # the oldest entries make room
        evaluate("lambert", [float(k) / 2.0])
    assert len(registry._BOUND_CACHE) == registry._BOUND_CACHE_SIZE


def test_a_bad_angle_after_a_good_one_is_still_refused():
    evaluate("lambert", [10.0, 20.0])
    with pytest.raises(ValueError, match="theta_i"):
        evaluate("lambert", [10.0, 91.0])
    with pytest.raises(ValueError, match="theta_i"):
        evaluate("lambert", [10.0, float("nan")])


@pytest.mark.parametrize("name", ["lambert+vh-rough", "oren-nayar+vh-rough"])
def test_a_combined_model_without_its_lobe_has_no_divergence(name):
    """Hypothesis found 0 * inf at theta_i = theta_r = 90 deg forward with diffuse_fraction 1: the
    lobe has no weight there, so the value is the diffuse model's (0), with the lobe's inf kept for
    every d < 1."""
    assert evaluate(name, 90.0, 90.0, 0.0, diffuse_fraction=1.0, slope=0.001) == 0.0
    assert evaluate(name, 90.0, 90.0, 0.0, diffuse_fraction=0.5, slope=0.001) == np.inf
