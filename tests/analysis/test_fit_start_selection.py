"""The multistart's start selection on the start mesh (analysis.fitting.fit._grid_minima,
_diverse_starts) against brute-force loops over every row and its neighbours: random meshes with
ties, plateaus, rows the model cannot evaluate (BAD_COST) and non-finite costs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analysis.fitting.fit import _diverse_starts, _grid_minima
from analysis.fitting.problem import BAD_COST


def _brute_minima(cost: np.ndarray, shape: tuple[int, ...]) -> list[int]:
    """Rows no neighbour along any axis undercuts and some finite neighbour exceeds, best first
    (stable); the best finite row when there is none."""
    order = [int(i) for i in np.argsort(cost, kind="stable") if cost[i] < BAD_COST]
    c = cost.reshape(shape)
    out = []
    for i in order:
        at = np.unravel_index(i, shape)
        low, strict = True, False
        for ax in range(len(shape)):
            for step in (-1, 1):
                k = at[ax] + step
                nb = c[at[:ax] + (k,) + at[ax + 1 :]] if 0 <= k < shape[ax] else np.inf
                low &= bool(c[at] <= nb)
                strict |= bool(c[at] < nb < BAD_COST)
        if low and strict:
            out.append(i)
    return out if out else order[:1]


def _brute_profiled(grid: np.ndarray, cost: np.ndarray, shape: tuple[int, ...]) -> tuple[list[int], int]:
    """Per value of the coordinate with the fewest values (ascending): its best finite row."""
    j = int(np.argmin(shape))
    rows = []
    for value in np.unique(grid[:, j]):
        cands = [i for i in range(len(cost)) if grid[i, j] == value and cost[i] < BAD_COST]
        if cands:
            rows.append(min(cands, key=lambda i: (cost[i], i)))
    return rows, j


@pytest.mark.parametrize("seed", range(40))
def test_start_selection_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(x) for x in rng.integers(1, 6, size=int(rng.integers(2, 4))))
    axes = [np.sort(rng.choice(np.linspace(-5.0, 5.0, 41), size=k, replace=False)) for k in shape]
    grid = np.array(list(itertools.product(*axes)))
    n = grid.shape[0]
    cost = rng.integers(0, 5, size=n).astype(float)  # few levels: ties and plateaus
    cost[rng.random(n) < 0.2] = BAD_COST
    cost[rng.random(n) < 0.05] = np.inf
    assert _grid_minima(cost, shape).tolist() == _brute_minima(cost, shape)
    picked, profiled, j = _diverse_starts(grid, shape, cost, 4)
    want, want_j = _brute_profiled(grid, cost, shape)
    if want:
        assert j == want_j
    assert profiled.tolist() == want
    expect = [i for i in _brute_minima(cost, shape) if i not in want][:4]
    if not expect and not want and any(cost < BAD_COST):
        expect = [int(np.argsort(cost, kind="stable")[0])]
    assert picked.tolist() == expect
