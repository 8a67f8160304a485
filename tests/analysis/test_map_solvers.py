"""Per-pixel solvers of the roughness map against independent references, on synthetic stacks
built from analysis.models.evaluate (the single source of truth)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from analysis.maps.design import build_design
from analysis.maps.register import SampleBox, block_mean, refine_box, register
from analysis.maps.roughness_map import fit_stack, roughness_map
from analysis.maps.solve_corrected_bk import fit_corrected_bk
from analysis.maps.solve_vh import fit_vh, slope_from_beta
from analysis.models import evaluate

ANGLES = np.arange(0.0, 90.0, 5.0)  # 0..85 deg


def stack_from_models(model, slope, n=None, scale=1e4):
    """(J, P) intensities of MODEL at ANGLES for per-pixel slope (and n)."""
    params = {"slope": np.asarray(slope)[None, :]}
    if n is not None:
        params["n"] = np.asarray(n)[None, :]
    return scale * np.asarray(evaluate(model, ANGLES[:, None], **params), dtype=float)


def test_design_terms_are_the_co_located_ones():
    d = build_design("vh-rough", ANGLES)
    th = np.radians(ANGLES)
    assert d.usable.all()
    assert np.allclose(d.t, np.tan(th) ** 2, rtol=1e-10, atol=1e-10)
    assert np.allclose(d.offset - d.offset[0], -np.log(np.cos(th)), atol=1e-10)
    assert d.structure_error < 1e-9
    # the fresnel table interpolates ln[1 - f]^2 (relative to 0 deg) to < 1e-8 off the nodes
    db = build_design("fresnel-rough", ANGLES)
    n_test = np.array([1.0137, 1.333, 1.5071, 2.4449])
    lv, _ = db.table(n_test)
    exact = np.log(stack_from_models("fresnel-rough", np.full(4, 2.0), n_test)) + 0.25 / 4.0 * db.t[:, None]
    exact -= exact[:1]
    assert np.max(np.abs(lv - exact)) < 1e-8


def test_design_rejects_models_without_a_map_solver():
    with pytest.raises(ValueError, match="no per-pixel solver"):
        build_design("oren-nayar", ANGLES)


def test_design_flags_grazing_angles_unusable():
    d = build_design("vh-rough", np.array([0.0, 30.0, 60.0, 90.0]))
    assert d.usable.tolist() == [True, True, True, False]


def test_vh_noiseless_is_exact_and_matches_weighted_polyfit():
    rng = np.random.default_rng(0)
    m = rng.uniform(0.05, 3.0, 500)
    d = build_design("vh-rough", ANGLES)
    i = stack_from_models("vh-rough", m)
    ok = i > 1e-300
    w = np.where(ok, i / i.max(axis=0), 0.0)
    fit = fit_vh(np.log(np.where(ok, i, 1.0)), w, d.t, d.offset, reweight=False)
    slope, _ = slope_from_beta(fit.beta, fit.sigma_beta)
    assert np.allclose(slope, m, rtol=1e-9)
    # with noise: identical to numpy's weighted polynomial fit of the same line
    noisy = rng.poisson(i[:, :20] * 1e-1).astype(float)
    good = noisy > 0
    y = np.log(np.where(good, noisy, 1.0)) - d.offset[:, None]
    w = np.where(good, noisy, 0.0)
    fit = fit_vh(y + d.offset[:, None], w, d.t, d.offset, reweight=False, slope_bounds=(1e-3, 1e3))
    for p in range(20):
        sel = good[:, p]
        c = np.polyfit(d.t[sel], y[sel, p], 1, w=np.sqrt(w[sel, p]))
        assert fit.beta[p] == pytest.approx(-c[0], rel=1e-8)


def test_vh_uncertainty_is_calibrated():
    rng = np.random.default_rng(1)
    m = np.full(4000, 0.6)
    d = build_design("vh-rough", ANGLES)
    i = stack_from_models("vh-rough", m, scale=2e6)  # ~5e4 e- at 0 deg
    noisy = rng.poisson(i).astype(float)
    ok = noisy > 0
    fit = fit_vh(np.log(np.where(ok, noisy, 1.0)), np.where(ok, noisy, 0.0), d.t, d.offset)
    slope, sig = slope_from_beta(fit.beta, fit.sigma_beta)
    pull = (slope - m) / sig
    assert abs(np.mean(pull)) < 0.1
    assert 0.85 < np.std(pull) < 1.15


def test_corrected_bk_recovers_slope_and_n_and_matches_curve_fit():
    rng = np.random.default_rng(2)
    m = rng.uniform(0.3, 1.2, 300)
    n = rng.uniform(1.2, 2.5, 300)
    d = build_design("fresnel-rough", ANGLES)
    i = stack_from_models("fresnel-rough", m, n)
    w = i / i.max(axis=0)
    fit = fit_corrected_bk(np.log(i), w, d.t, d.table)
    slope, _ = slope_from_beta(fit.beta, fit.sigma_beta)
    assert np.allclose(slope, m, rtol=1e-6)
    assert np.allclose(fit.n, n, atol=1e-5)
    # noisy pixels: the same optimum as scipy's curve_fit on the same weighted log objective
    noisy = rng.poisson(i[:, :8] * 0.5).astype(float)
    ok = noisy > 0
    wn = np.where(ok, noisy, 0.0)
    fit = fit_corrected_bk(np.log(np.where(ok, noisy, 1.0)), wn, d.t, d.table)
    for p in range(8):
        sel = ok[:, p]
        if fit.at_bound[p]:
            continue

        def f(theta, a, slope, nn):
            return a + np.log(evaluate("fresnel-rough", theta, slope=slope, n=nn))

        popt, _ = optimize.curve_fit(
            f,
            ANGLES[sel],
            np.log(noisy[sel, p]),
            p0=[fit.a[p] + 1, 0.5 / np.sqrt(fit.beta[p]), fit.n[p]],
            sigma=1 / np.sqrt(wn[sel, p]),
            bounds=([-np.inf, 0.01, 1.0001], [np.inf, 10, 3.0]),
        )
        assert 0.5 / np.sqrt(fit.beta[p]) == pytest.approx(popt[1], rel=1e-4)
        assert fit.n[p] == pytest.approx(popt[2], abs=1e-3 * max(1.0, fit.sigma_n[p]))


def test_corrected_bk_respects_bounds():
    d = build_design("fresnel-rough", ANGLES)
    i = stack_from_models("fresnel-rough", np.array([0.5, 0.5]), np.array([2.8, 1.3]))
    y, w = np.log(i), i / i.max(axis=0)
    fit = fit_corrected_bk(y, w, d.t, d.table, n_bounds=(1.4, 2.0))
    assert fit.at_bound.all() and np.all(np.isfinite(fit.beta))
    assert set(fit.n.tolist()) <= {1.4, 2.0}
    # the bounded optimum: no better chi^2 anywhere on [1.4, 2.0] (checked at both ends and inside)
    for lo, hi in [(1.4, 1.4001), (1.9999, 2.0), (1.6, 1.8)]:
        other = fit_corrected_bk(y, w, d.t, d.table, n_bounds=(lo, hi))
        assert np.all(fit.chi2 <= other.chi2 * (1 + 1e-9))


@pytest.mark.parametrize("model", ["vh-rough", "corrected-bk"])
def test_masked_black_and_saturated_angles(model):
    """Black (<= 0), saturated (NaN: masked) and too few angles: finite output, clear flags."""
    d = build_design(model, ANGLES)
    n = None if model == "vh-rough" else np.full(4, 1.5)
    i = stack_from_models(model, np.full(4, 0.5), n)
    i[:, 1] = 0.0  # an all-black pixel
    i[1:, 2] = np.nan  # only one valid angle
    i[:3, 3] = np.nan  # saturated at the three most frontal angles: still fitted from the rest
    out = fit_stack(i[:, None, :], d)
    assert np.all(np.isfinite(out[[0, 2, 4, 5, 6, 7]]))
    assert not np.isnan(out).any()
    valid = out[4, 0] > 0.5
    assert valid.tolist() == [True, False, False, True]
    assert out[1, 0, 1] == np.inf and out[0, 0, 1] == 0.0
    assert out[0, 0, 3] == pytest.approx(0.5, rel=1e-6)


def test_refine_box_finds_sub_pixel_edges():
    img = np.full((60, 80), 10.0)
    x0, x1, y0, y1 = 20.3, 61.75, 10.6, 50.2
    cols = np.clip(np.minimum(np.arange(80) + 1, x1) - np.maximum(np.arange(80), x0), 0, 1)
    rows = np.clip(np.minimum(np.arange(60) + 1, y1) - np.maximum(np.arange(60), y0), 0, 1)
    img += 500.0 * rows[:, None] * cols[None, :]
    box = refine_box(img, (20, 10, 62, 51))
    assert box.x0 == pytest.approx(x0, abs=1e-9) and box.x1 == pytest.approx(x1, abs=1e-9)
    assert box.y0 == pytest.approx(y0, abs=1e-9) and box.y1 == pytest.approx(y1, abs=1e-9)


def test_register_maps_sample_coordinates():
    """A ramp in u painted on a foreshortened sample comes back as the same ramp at every angle."""
    shape = (30, 50)
    out = []
    for c in (1.0, 0.5, 0.2):
        img = np.zeros((40, 120))
        x0, x1 = 60 - 40 * c, 60 + 40 * c
        xc = np.arange(120) + 0.5
        u = (xc - x0) / (x1 - x0)
        img[5:35] = np.where((u > 0) & (u < 1), 100.0 * u, 0.0)[None, :]
        out.append(register([img], [SampleBox(x0, 5.0, x1, 35.0)], shape, inset=(0.1, 0.1))[0])
    u_grid = 0.1 + (np.arange(50) + 0.5) / 50 * 0.8
    for o in out:
        assert np.allclose(o, 100.0 * u_grid[None, :], atol=1e-3)


def test_block_mean_and_sample_narrower_than_block():
    s = np.arange(2 * 5 * 7, dtype=np.float32).reshape(2, 5, 7)
    b = block_mean(s, 3)
    assert b.shape == (2, 1, 2)
    assert b[0, 0, 0] == pytest.approx(s[0, :, :3].mean())
    one = block_mean(s, 16)  # narrower than the block: one tile
    assert one.shape == (2, 1, 1) and one[1, 0, 0] == pytest.approx(s[1].mean())
    s[0, 0, 0] = np.nan
    assert np.isnan(block_mean(s, 3)[0, 0, 0]) and np.isfinite(block_mean(s, 3)[0, 0, 1])


def test_registered_stack_entry_and_saturation_level():
    """Plain arrays already in sample coordinates, with a saturation level masking clipped pixels."""
    rng = np.random.default_rng(3)
    m = np.linspace(0.3, 0.9, 12)[None, :] * np.ones((8, 1))
    i = 1e6 * np.asarray(evaluate("vh-rough", ANGLES[:, None, None], slope=m[None]))
    i = rng.poisson(i).astype(np.float32)
    sat = float(0.8 * i[0].max())  # the smoothest pixels clip at the frontal angles
    clipped = np.minimum(i, sat)
    res = roughness_map(list(zip(ANGLES, clipped, strict=True)), "vh-rough", registered=True, saturation=sat)
    assert res.valid.all()
    assert np.median(np.abs(res.slope / m - 1)) < 0.02
    # without the mask the clipped frontal pixels bias the slope upwards
    biased = roughness_map(list(zip(ANGLES, clipped, strict=True)), "vh-rough", registered=True)
    hit = (i >= sat).any(axis=0)
    assert np.mean(np.abs(biased.slope[hit] / m[hit] - 1)) > np.mean(np.abs(res.slope[hit] / m[hit] - 1))
    assert not np.isnan(res.slope).any() and not np.isnan(res.slope_sigma).any()


@pytest.mark.parametrize("slope", [0.05, 0.2, 5.0])
@pytest.mark.parametrize("n", [None, 1.01, 2.9])
def test_extreme_slopes_and_indices_are_finite_and_right(slope, n):
    """Smooth (m = 0.05: only the first angles carry signal, the rest underflow to 0 and are masked)
    to very rough (m = 5), n near 1 and near the upper bound; angles up to 89.99 deg."""
    model = "vh-rough" if n is None else "fresnel-rough"
    angles = np.concatenate([np.arange(0.0, 90.0, 2.5), [89.99, 90.0]])
    d = build_design(model, angles)
    assert not d.usable[-1] and not d.usable[-2]  # edge-on: no information, not NaN
    params = {"slope": slope} if n is None else {"slope": slope, "n": n}
    i = 1e6 * np.asarray(evaluate(model, angles, **params), dtype=float)
    stack = np.where(d.usable[:, None, None], i[:, None, None], np.nan).repeat(2, axis=2)
    keep = d.usable
    from analysis.maps.design import Design
    from analysis.maps.solve_corrected_bk import FresnelTable

    table = None if d.table is None else FresnelTable(d.table.n_grid, d.table.values[:, keep])
    sub = Design(model, angles[keep], keep[keep], d.t[keep], d.offset[keep], table, d.structure_error)
    out = fit_stack(stack[keep], sub)
    assert not np.isnan(out).any()
    assert out[4].all()  # valid
    assert out[0, 0, 0] == pytest.approx(slope, rel=1e-5)
    if n is not None:
        assert out[2, 0, 0] == pytest.approx(n, abs=2e-4)


# --- fresnel-rough solver (variable projection on n): exactness, bounds, masks, curve_fit -----------


def _bk_inputs(i):
    ok = np.isfinite(i) & (i > 0)
    w = np.where(ok, i, 0.0)
    w = w / np.where(w.max(axis=0) > 0, w.max(axis=0), 1.0)
    return np.log(np.where(ok, i, 1.0)), w


@pytest.mark.parametrize("m", [0.1, 0.45, 1.5, 3.0])
def test_corrected_bk_noiseless_exact_over_slope_and_index_range(m):
    n = np.array([1.02, 1.1, 1.33, 1.6, 2.05, 2.5, 2.95])
    d = build_design("fresnel-rough", ANGLES)
    y, w = _bk_inputs(stack_from_models("fresnel-rough", np.full(n.size, m), n))
    fit = fit_corrected_bk(y, w, d.t, d.table)
    slope, _ = slope_from_beta(fit.beta, fit.sigma_beta)
    assert np.allclose(slope, m, rtol=1e-6)
    assert np.allclose(fit.n, n, atol=1e-5)
    assert np.all(fit.chi2 < 1e-12) and fit.valid.all() and not fit.at_bound.any()
    # σ → 0 with the residuals, χ² = 0 exactly included (it gave the nodes' spread, σ_n 0.58-1.1)
    assert np.all(fit.sigma_n < 1e-6) and np.all(fit.sigma_beta < 1e-6), (fit.chi2, fit.sigma_n)


def test_scan_nodes_cover_the_bounds_and_are_increasing():
    from analysis.maps.solve_corrected_bk import scan_nodes

    for lo, hi in [(1.0001, 3.0), (1.4, 2.0), (1.01, 1.04), (1.2, 3.0)]:
        nodes = scan_nodes((lo, hi), 24)
        assert nodes[0] == pytest.approx(lo, rel=1e-12) and nodes[-1] == pytest.approx(hi, rel=1e-12)
        assert np.all(np.diff(nodes) > 0)
    with pytest.raises(ValueError, match="n bounds"):
        scan_nodes((0.9, 2.0), 24)


def _dense_profile_min(y, w, d, lo, hi):
    """min over a dense n grid of the profile chi^2 (each n fitted alone in a tiny range)."""
    grid = np.linspace(lo, hi, 300)
    best = np.full(y.shape[1], np.inf)
    for a, b in zip(grid[:-1], grid[1:], strict=True):
        best = np.minimum(best, fit_corrected_bk(y, w, d.t, d.table, n_bounds=(a, b)).chi2)
    return best


def test_corrected_bk_n_beyond_the_range_gives_the_bounded_global_optimum():
    """True n outside the fitted range: n = 1.00002 (below the table) ends exactly on the lower
    bound, flagged; n = 3.6 (above) is better matched by the other chi^2(n) basin near n = 1.09
    than by n = 3, and the solver finds that; n = 1.2 fitted in [1.4, 2.0]. In every case no n in
    the range has a lower chi^2 (dense profile), and at_bound is set exactly when n is on a bound."""
    d = build_design("fresnel-rough", ANGLES)
    i = np.column_stack(
        [
            stack_from_models("fresnel-rough", np.array([0.5]), np.array([1.00002])),
            stack_from_models("fresnel-rough", np.array([0.5]), np.array([3.6])),
            stack_from_models("fresnel-rough", np.array([0.8]), np.array([1.2])),
        ]
    )
    rng = np.random.default_rng(11)
    noisy = rng.poisson(i * 1e4).astype(float)  # 1e8 e- at 0 deg
    for data in (i, noisy):
        y, w = _bk_inputs(data)
        for lo, hi in [(1.0001, 3.0), (1.4, 2.0)]:
            fit = fit_corrected_bk(y, w, d.t, d.table, n_bounds=(lo, hi))
            # within the default Newton tolerance (xtol 1e-4: chi^2 to ~1e-8 relative)
            assert np.all(fit.chi2 <= _dense_profile_min(y, w, d, lo, hi) * (1 + 1e-7) + 1e-18)
            on_bound = np.isclose(fit.n, lo, rtol=1e-12) | np.isclose(fit.n, hi, rtol=1e-12)
            beta_bound = np.isclose(fit.beta, 0.25 / 10.0**2) | np.isclose(fit.beta, 0.25 / 0.01**2)
            assert np.array_equal(fit.at_bound, on_bound | beta_bound)
            assert np.all(np.isfinite(fit.sigma_beta))
    fit = fit_corrected_bk(*_bk_inputs(i), d.t, d.table)
    assert fit.n[0] == pytest.approx(1.0001, rel=1e-12) and fit.at_bound[0]
    assert 1.0 < fit.n[1] < 1.2 and not fit.at_bound[1]


def test_corrected_bk_masked_nan_zero_saturated_and_degenerate_pixels_give_no_nan():
    """NaN, inf, zero and saturated (masked: weight 0) entries, all-masked pixels, pixels with 1, 2
    and 3 usable angles, and a constant pixel: every output finite or inf (σ), never NaN."""
    d = build_design("fresnel-rough", ANGLES)
    i = stack_from_models("fresnel-rough", np.full(8, 0.6), np.full(8, 1.7))
    i[:, 0] = np.nan
    i[:, 1] = 0.0
    i[2:, 2] = np.nan  # two angles
    i[3:, 3] = 0.0  # three angles: exactly determined, σ undetermined (no dof)
    i[[1, 4, 7], 4] = np.inf
    i[:, 5] = 1.0  # flat: no decay at all, slope at its upper bound
    i[:4, 6] = np.nan  # saturated frontal angles, still fitted from the rest
    y, w = _bk_inputs(i)
    fit = fit_corrected_bk(y, w, d.t, d.table)
    for name in ("a", "beta", "n", "sigma_a", "sigma_beta", "sigma_n", "chi2"):
        assert not np.isnan(getattr(fit, name)).any(), name
    assert fit.valid.tolist() == [False, False, False, True, True, True, True, True]
    assert np.isinf(fit.sigma_beta[3]) and fit.n_used[3] == 3
    assert fit.at_bound[5]
    for p in (4, 6, 7):
        assert 0.5 / np.sqrt(fit.beta[p]) == pytest.approx(0.6, rel=1e-6)
        assert fit.n[p] == pytest.approx(1.7, abs=1e-5)


def test_corrected_bk_chi2_never_worse_than_multistart_curve_fit():
    """On noisy pixels our chi^2 is never above the best of three curve_fit starts (same weighted
    log objective) beyond 1e-9 relative; where the optima coincide, m and n agree closely."""
    rng = np.random.default_rng(5)
    p = 12
    m = rng.uniform(0.3, 1.0, p)
    n = rng.uniform(1.3, 2.4, p)
    d = build_design("fresnel-rough", ANGLES)
    noisy = rng.poisson(stack_from_models("fresnel-rough", m, n, scale=2e3)).astype(float)
    y, w = _bk_inputs(noisy)
    fit = fit_corrected_bk(y, w, d.t, d.table)
    slope, sig_m = slope_from_beta(fit.beta, fit.sigma_beta)

    def f(theta, a, s, nn):
        return a + np.log(evaluate("fresnel-rough", theta, slope=s, n=nn))

    for k in range(p):
        sel = w[:, k] > 0
        best = None
        for p0 in ([y[0, k], 0.5, 1.5], [y[0, k], 0.8, 2.2], [y[0, k], 0.4, 1.15]):
            popt, _ = optimize.curve_fit(
                f,
                ANGLES[sel],
                y[sel, k],
                p0=p0,
                sigma=1 / np.sqrt(w[sel, k]),
                bounds=([-np.inf, 0.01, 1.0001], [np.inf, 10, 3.0]),
            )
            c = float(np.sum(w[sel, k] * (y[sel, k] - f(ANGLES[sel], *popt)) ** 2))
            if best is None or c < best[0]:
                best = (c, popt)
        assert fit.chi2[k] <= best[0] * (1 + 1e-9) + 1e-15
        if fit.chi2[k] >= best[0] * (1 - 1e-6):
            assert abs(slope[k] - best[1][1]) <= 1e-3 * sig_m[k]
            assert abs(fit.n[k] - best[1][2]) <= 1e-3 * fit.sigma_n[k]


def test_corrected_bk_compiled_kernel_matches_the_numpy_specification():
    """The numba scan/starts/Newton kernels give the numpy path's answers to rounding on noisy
    pixels over the slope and n range (small slopes: two chi^2(n) basins), with masked entries,
    all-masked and degenerate pixels, tight n bounds (n on a bound) and absolute weights."""
    rng = np.random.default_rng(11)
    p = 3000
    m = np.exp(rng.uniform(np.log(0.05), np.log(3.0), p))
    n = rng.uniform(1.05, 2.9, p)
    d = build_design("fresnel-rough", ANGLES)
    noisy = rng.poisson(stack_from_models("fresnel-rough", m, n, scale=3e3)).astype(float)
    noisy[rng.random(noisy.shape) < 0.05] = np.nan
    noisy[:, :3] = np.nan
    noisy[3:, 3] = np.nan
    y, w = _bk_inputs(noisy)
    for bounds, absolute in ((None, False), ((1.3, 2.0), False), (None, True)):
        a = fit_corrected_bk(y, w, d.t, d.table, n_bounds=bounds, absolute_weights=absolute, compiled=False)
        b = fit_corrected_bk(y, w, d.t, d.table, n_bounds=bounds, absolute_weights=absolute, compiled=True)
        assert np.array_equal(a.valid, b.valid) and np.array_equal(a.at_bound, b.at_bound)
        assert np.array_equal(a.n_used, b.n_used)
        v = a.valid & np.isfinite(a.sigma_beta)
        assert v.sum() > 0.9 * p
        assert np.all(np.abs(a.beta - b.beta)[v] <= 1e-8 * a.sigma_beta[v])
        assert np.all(np.abs(a.n - b.n)[v] <= 1e-8 * a.sigma_n[v])
        assert np.allclose(b.sigma_beta[v], a.sigma_beta[v], rtol=1e-8)
        assert np.allclose(b.sigma_n[v], a.sigma_n[v], rtol=1e-8)
        assert np.allclose(b.chi2, a.chi2, rtol=1e-9, atol=1e-12)
        assert np.array_equal(np.isinf(a.sigma_beta), np.isinf(b.sigma_beta))
