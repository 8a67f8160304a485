"""The series kernel's peak class (PEAK8): the widths' vectorised pre-pass, the lower bound that
gates the proven stride rule, and exact walks whose left side ends at m = 1 in one block."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import mpmath as mp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from series_reference import series_mp  # noqa: E402

from analysis.models import exponential_series, gaussian_series  # noqa: E402

FUNCS = {"gauss": gaussian_series, "exp": exponential_series}


def test_pre_pass_widths_equal_the_scalar_ones() -> None:
    """_widths (one vectorised loop per call) gives _one's own width min((-l'')^-1/2, 4 sqrt(m + 1))
    from _d2 to the bit, over peaks from m = 1 to 1e7 and q from negligible to dominant."""
    from analysis.models.bk_series_kernel import _d2, _widths

    rng = np.random.default_rng(71)
    m0 = 10 ** rng.uniform(0.0, 7.0, 5000)
    q = np.sqrt(4.0 * m0 * m0 * 10 ** rng.uniform(-6.0, 2.0, m0.size))
    out = np.empty(m0.size)
    _widths(m0, q, out, m0.size)
    ref = np.array([min(1.0 / math.sqrt(max(-_d2(True, m, 0.25 * qq * qq), 1e-300)), 4.0 * math.sqrt(m + 1.0))
                    for m, qq in zip(m0, q, strict=True)])
    assert np.array_equal(out, ref)


@pytest.mark.parametrize("gauss", [True, False])
def test_the_proven_rules_aliasing_bound_is_at_least_its_gate(gauss: bool) -> None:
    """_stride skips rule (b) where lest + g - _LN_A0 < D: that needs _alias(h) >= e^(_LN_A0 - g) for
    every stride h >= 2 at g >= 2 (else a stride the rule would have taken is lost; the results stay
    within the tolerance either way, as the exact walk is taken)."""
    from analysis.models.bk_series_kernel import _LN_A0, _alias

    rng = np.random.default_rng(72)
    for g in np.concatenate([[2.0, 2.0001, 3.0], 10 ** rng.uniform(math.log10(2.0), 2.5, 300)]):
        lng = math.log(g)
        floor = math.exp(_LN_A0 - g)
        for h in range(2, 200):
            assert _alias(gauss, g, lng, h) >= floor, (g, h)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_narrow_peaks_near_the_cut_against_mpmath(kind: str) -> None:
    """Peaks at m = 2..12 (g 1.5-12), whose exact walk sums its left side down to m = 1 in one block
    where it fits: within the tolerance of 30-digit sums, bound <= tol, in small and grouped calls."""
    rng = np.random.default_rng(73)
    g = rng.uniform(1.5, 12.0, 24)
    q = 10 ** rng.uniform(-2.0, 0.7, g.size)
    ref = np.array([float(mp.log(series_mp(kind, float(a), float(b)))) for a, b in zip(g, q, strict=True)])
    big_g = np.concatenate([g, rng.uniform(1.5, 12.0, 400)])
    big_q = np.concatenate([q, 10 ** rng.uniform(-2.0, 0.7, 400)])
    for tol in (1e-10, 1e-15):
        small = FUNCS[kind](g, q, tol=tol)
        grouped = FUNCS[kind](big_g, big_q, tol=tol)
        for res in (small.log_value, grouped.log_value[:g.size]):
            assert np.all(np.abs(res - ref) <= max(tol, 1e-13)), tol
        assert np.all(small.bound <= tol) and np.all(grouped.bound <= tol)
