"""The map's own replacements of library calls whose imports cost more than the work (the
not-a-knot spline of `FresnelTable`, the two-column NNLS of the noise model) agree with the
libraries, and the thread-pool strips give the same map as dask's blocks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.optimize import nnls

from analysis.maps import roughness_map
from analysis.maps.design import build_design
from analysis.maps.noise import nnls2
from analysis.maps.solve_corrected_bk import not_a_knot_coefficients

ANGLES = np.arange(0.0, 90.0, 5.0)


def test_not_a_knot_coefficients_match_scipy_cubic_spline() -> None:
    design = build_design("corrected-bk", ANGLES)
    z = np.log(design.table.n_grid - 1.0)
    ours = not_a_knot_coefficients(z, design.table.values)
    ref = CubicSpline(z, design.table.values, axis=0, bc_type="not-a-knot").c
    assert np.max(np.abs(ours - ref)) <= 1e-12 * np.max(np.abs(ref))
    rng = np.random.default_rng(3)
    for k in (4, 5, 9, 40):  # uneven nodes, several columns
        x = np.sort(rng.uniform(-2.0, 3.0, k))
        y = rng.normal(size=(k, 3))
        ref = CubicSpline(x, y, axis=0, bc_type="not-a-knot").c
        assert np.allclose(not_a_knot_coefficients(x, y), ref, rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match=">= 4 nodes"):
        not_a_knot_coefficients(np.arange(3.0), np.zeros(3))


def test_nnls2_matches_scipy_nnls_on_every_face() -> None:
    rng = np.random.default_rng(5)
    faces = set()
    for _ in range(400):
        a = np.abs(rng.normal(size=(12, 2))) * rng.uniform(0.1, 10.0, 2)
        b = a @ rng.normal(0.0, 1.0, 2) + rng.normal(0.0, 0.3, 12)
        ours, (ref, _) = nnls2(a, b), nnls(a, b)
        assert np.all(ours >= 0)
        assert np.sum((a @ ours - b) ** 2) <= np.sum((a @ ref - b) ** 2) * (1 + 1e-12) + 1e-24
        assert np.allclose(ours, ref, rtol=1e-8, atol=1e-10)
        faces.add(tuple(ours > 0))
    assert faces == {(True, True), (True, False), (False, True), (False, False)}


def _stack(rng: np.random.Generator) -> dict[float, np.ndarray]:
    from analysis.models import evaluate

    v, u = np.mgrid[0:48, 0:40] / 40.0
    m = 0.5 + 0.2 * u
    n = 1.5 + 0.3 * v
    return {
        float(a): rng.poisson(4e4 * np.asarray(evaluate("corrected-bk", float(a), slope=m, n=n))).astype(
            np.float32
        )
        for a in ANGLES
    }


def test_thread_strips_give_the_same_map_as_dask_blocks() -> None:
    frames = _stack(np.random.default_rng(7))
    kw = {"registered": True, "chunk": 16}
    pool = roughness_map(frames, "corrected-bk", **kw)
    sync = roughness_map(frames, "corrected-bk", scheduler="sync", **kw)
    blocks = roughness_map(frames, "corrected-bk", scheduler="processes", **kw)
    for other in (sync, blocks):
        assert np.array_equal(pool.slope, other.slope)
        assert np.array_equal(pool.n, other.n)
        assert np.array_equal(pool.n_sigma, other.n_sigma)
        assert np.array_equal(pool.valid, other.valid)
    assert pool.valid.all()


def test_register_masks_only_bad_pixels_within_reach() -> None:
    from analysis.maps.register import SampleBox, register

    img = np.ones((40, 60), dtype=np.float32)
    box = SampleBox(10.0, 8.0, 50.0, 30.0)
    far = np.zeros(img.shape, dtype=bool)
    far[0, 0] = far[39, 59] = True  # background, beyond every interpolation neighbour
    near = np.zeros(img.shape, dtype=bool)
    near[20, 30] = True
    edge = np.zeros(img.shape, dtype=bool)
    edge[29, 49] = True  # the last row and column the sample coordinates reach
    out = register([img, img, img], [box] * 3, (22, 40), (0.0, 0.0), [far, near, edge])
    assert np.all(np.isfinite(out[0]))
    assert 0 < np.count_nonzero(np.isnan(out[1])) <= 4
    assert np.count_nonzero(np.isnan(out[2])) >= 1


def _centres_by_definition(ok: np.ndarray, lag: int) -> list[np.ndarray]:
    """Eq. (C3)'s triple centres pixel by pixel: the centre and its members L apart along the axis
    each have all 24 neighbours (i L, j L), i, j in -2..2, inside the map and valid."""
    from analysis.maps.calibrate import RING

    ny, nx = ok.shape

    def has_t(r: int, c: int) -> bool:
        for dy in range(-RING, RING + 1):
            for dx in range(-RING, RING + 1):
                rr, cc = r + dy * lag, c + dx * lag
                if not (0 <= rr < ny and 0 <= cc < nx and ok[rr, cc]):
                    return False
        return True

    t = np.array([[has_t(r, c) for c in range(nx)] for r in range(ny)])
    out = []
    for dr, dc in ((lag, 0), (0, lag)):
        cen = [
            r * nx + c
            for r in range(ny)
            for c in range(nx)
            if 0 <= r - dr and r + dr < ny and 0 <= c - dc and c + dc < nx
            and t[r, c] and t[r - dr, c - dc] and t[r + dr, c + dc]
        ]
        out.append(np.array(cen, dtype=np.int64))
    return out


def test_shape_centres_match_their_definition_with_and_without_invalid_pixels() -> None:
    """calibrate.shape_centres (the rectangles of an all-valid map, the search otherwise) gives
    the triple centres of Eq. (C3) by their definition, in ascending order."""
    from analysis.maps.calibrate import shape_centres

    rng = np.random.default_rng(5)
    for ny, nx, lag in ((37, 45, 3), (30, 26, 2), (25, 60, 3)):
        for ok in (np.ones((ny, nx), dtype=bool), rng.random((ny, nx)) > 0.01):
            got, want = shape_centres(ok, lag), _centres_by_definition(ok, lag)
            for g, w in zip(got, want, strict=True):
                assert np.array_equal(g, w)
    assert all(c.size == 0 for c in shape_centres(np.ones((12, 40), dtype=bool), 3))  # < 4L + 1 rows


def test_scale_parts_of_an_all_valid_map_use_every_triple() -> None:
    """calibrate.scale_parts without the search (every pixel valid): k of Eq. (C2) is the median
    over every triple of both axes, computed here from its definition."""
    from analysis.maps.calibrate import scale_parts

    rng = np.random.default_rng(8)
    x = rng.standard_normal((60, 70))
    k, _, triples = scale_parts(x, np.ones(x.shape), np.ones(x.shape, dtype=bool), lag=3)
    rows = x[3:-3] - 0.5 * (x[:-6] + x[6:])
    cols = x[:, 3:-3] - 0.5 * (x[:, :-6] + x[:, 6:])
    d = np.concatenate([rows.ravel(), cols.ravel()])
    assert triples == 54 * 70 + 60 * 64 == d.size
    assert k == pytest.approx(np.median(np.abs(d) / np.sqrt(1.5)) / 0.6744897501960817, rel=1e-12)
