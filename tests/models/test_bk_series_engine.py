"""The log-space B-K series engine: accuracy over g = 1e-8 .. 1e8 against mpmath, the Ei identity,
the reported terms/bound, bounded work as g grows, and the small/large-g limits."""

from __future__ import annotations

import sys
from pathlib import Path

import mpmath as mp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from series_reference import series_mp  # noqa: E402

from analysis.models import exponential_series, gaussian_series  # noqa: E402

FUNCS = {"gauss": gaussian_series, "exp": exponential_series}


def _sample(rng: np.random.Generator, n: int, gmax_exp: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """(g, vxy T) pairs spanning every regime: Poisson peak, q-shifted peak, boundary peak."""
    g = 10 ** rng.uniform(-8.0, gmax_exp, n)
    # q from negligible to dominant: a/g = q^2/(4g) from 1e-6 to 1e3
    q = np.sqrt(4 * g * 10 ** rng.uniform(-6.0, 3.0, n)) + 10 ** rng.uniform(-3, 1.5, n)
    g[:6] = [1e-8, 1e-3, 1.0, 50.0, 1e4, 1e8]
    q[:6] = [0.0, 1.0, 3.0, 0.5, 10.0, 100.0]
    return g, q


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_series_matches_mpmath_over_all_regimes(kind: str) -> None:
    rng = np.random.default_rng(7 if kind == "gauss" else 8)
    g, q = _sample(rng, 70, gmax_exp=5.0)
    # a few very large g (each mpmath reference costs ~0.5 s)
    g = np.concatenate([g, [3e6, 1e8]])
    q = np.concatenate([q, [2e3, 3e4]])
    res = FUNCS[kind](g, q, tol=1e-15)
    assert np.all(res.bound <= 1e-15 * 10)
    worst = 0.0
    for gi, qi, v, lv in zip(g, q, res.value, res.log_value, strict=True):
        r = series_mp(kind, float(gi), float(qi))
        lr = float(mp.log(r))
        # relative error of the value = absolute error of its logarithm
        err = abs(lv - lr)
        if 1e-300 < abs(float(r)) < 1e300:
            assert err <= 1e-12, f"{kind} g={gi} q={qi}: rel err {err:.3g}"
            assert float(abs(mp.mpf(float(v)) / r - 1)) <= 1e-12
            worst = max(worst, err)
        else:  # the value under/overflows; its logarithm is still right to 1e-15 relative
            assert err <= 1e-15 * abs(lr)
    assert worst < 1e-12


@pytest.mark.parametrize("g", [1e-8, 1e-3, 0.5, 3.0, 40.0, 400.0, 1e4, 1e6, 1e8])
def test_ei_identity_at_zero_vxy(g: float) -> None:
    """sum g^m / (m m!) = Ei(g) - gamma - ln g (models.md), so S = e^-g (Ei(g) - gamma - ln g)."""
    with mp.workdps(40):
        G = mp.mpf(g)
        ref = mp.exp(-G) * (mp.ei(G) - mp.euler - mp.log(G))
    got = gaussian_series(g, 0.0).value
    assert float(abs(mp.mpf(float(got)) / ref - 1)) < 1e-12


def test_large_g_tends_to_one_over_g() -> None:
    """e^-g sum -> 1/g as g -> infinity (and with q, to exp(-q^2/4g)/g: Eq. 4)."""
    g = np.array([1e4, 1e6, 1e8, 1e10])
    r = gaussian_series(g, 0.0).value * g
    assert np.all(np.abs(r - 1) < 3.0 / g)
    q = np.sqrt(g) * 3.0
    r2 = gaussian_series(g, q).value * g / np.exp(-(q**2) / (4 * g))
    assert np.all(np.abs(r2 - 1) < 30.0 / g)


def test_small_g_is_the_first_term() -> None:
    """As g -> 0 the series is its first term g exp(-(g + q^2/4)) (Eq. 3) up to O(g)."""
    g = np.array([1e-8, 1e-6, 1e-4])
    q = np.array([0.3, 1.0, 2.0])
    r = gaussian_series(g, q).value / (g * np.exp(-(g + q**2 / 4)))
    assert np.all(np.abs(r - 1) < 2 * g * np.exp(q**2 / 8))
    assert gaussian_series(0.0, 1.0).value == 0.0
    assert gaussian_series(0.0, 1.0, over_g=True).value == pytest.approx(np.exp(-0.25), rel=1e-15)
    assert exponential_series(0.0, 2.0, over_g=True).value == pytest.approx(5.0**-1.5, rel=1e-15)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_work_is_bounded_as_g_grows(kind: str) -> None:
    """Terms or nodes used stay bounded for g from 1e3 to 1e14 (no O(sqrt g) sum): at most 32, plus
    what the walks' blocks overshoot (each side sums whole blocks: up to _BLOCK - 1 terms more)."""
    from analysis.models.bk_series_kernel import _BLOCK

    g = 10 ** np.linspace(3, 14, 200)
    q = np.sqrt(g) * np.linspace(0.01, 5, 200)
    res = FUNCS[kind](g, q)
    assert res.quadrature[g > 1e4].all()
    assert res.max_terms <= 32 + 2 * (_BLOCK - 1)
    assert np.all(np.isfinite(res.log_value))


@pytest.mark.parametrize("tol", [1e-6, 1e-10, 1e-15])
def test_tolerance_is_met_and_reported(tol: float) -> None:
    rng = np.random.default_rng(3)
    g, q = _sample(rng, 40, gmax_exp=4.0)
    res = gaussian_series(g, q, tol=tol)
    tight = gaussian_series(g, q, tol=1e-16)
    assert res.tol == tol
    assert np.all(res.bound <= 10 * tol)
    assert np.all(np.abs(res.log_value - tight.log_value) <= 10 * tol + 1e-13)
    assert np.all(res.n_terms >= 1)


def test_cheaper_tolerance_uses_fewer_terms() -> None:
    g = np.geomspace(1e-3, 1e3, 50)
    loose = gaussian_series(g, 1.0, tol=1e-6).n_terms.sum()
    tight = gaussian_series(g, 1.0, tol=1e-15).n_terms.sum()
    assert loose < tight


def test_broadcasting_and_shape() -> None:
    res = gaussian_series(np.geomspace(1e-3, 1e6, 5)[:, None], np.array([0.0, 1.0, 10.0]))
    assert res.value.shape == (5, 3) and res.n_terms.shape == (5, 3)


@pytest.mark.parametrize("bad", [{"g": -1.0, "vxy_t": 1.0}, {"g": 1.0, "vxy_t": -2.0},
                                 {"g": np.nan, "vxy_t": 1.0}, {"g": 1.0, "vxy_t": 1.0, "tol": 0.5}])
def test_invalid_series_arguments(bad: dict) -> None:
    with pytest.raises(ValueError, match="g|vxy_t|tol"):
        gaussian_series(**bad)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_small_and_large_calls_agree(kind: str) -> None:
    """Small calls (<= 512 points) take a cheaper window/bucket path; both meet the tolerance."""
    rng = np.random.default_rng(11)
    g, q = _sample(rng, 1900, gmax_exp=8.0)
    big = FUNCS[kind](g, q)
    small = np.concatenate([FUNCS[kind](g[i:i + 19], q[i:i + 19]).log_value for i in range(0, g.size, 19)])
    assert np.all(np.abs(big.log_value - small) <= 1e-13 * np.maximum(1.0, np.abs(small)))


# --------------------------------------------------------------------------- the compiled kernel
def _mixed_sample(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The issue's mixed-regime sample (co-located): sigma 1e-3..20 um, sigma/T 0.03..5 (both
    log-uniform), lambda 0.4..0.8 um, theta 0..85 deg -> (g, vxy T)."""
    sigma = 10 ** rng.uniform(-3.0, np.log10(20.0), n)
    slope = 10 ** rng.uniform(np.log10(0.03), np.log10(5.0), n)
    k = 2.0 * np.pi / rng.uniform(0.4, 0.8, n)
    th = np.radians(rng.uniform(0.0, 85.0, n))
    return (2.0 * k * sigma * np.cos(th)) ** 2, 2.0 * k * (sigma / slope) * np.sin(th)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_mixed_regime_sample_meets_1e10_against_mpmath(kind: str) -> None:
    """Issue 10, item 4: error <= 1e-10 at tol 1e-10 on the mixed-regime sample (a different seed
    and size from bench/bench_series.py), plus g -> 0, g = 1e8 and theta = 85 deg extremes."""
    g, q = _mixed_sample(np.random.default_rng(101 if kind == "gauss" else 102), 30)
    keep = g < 300.0  # mpmath costs ~0.3 s per point above; wide peaks: next test and two large g
    g = np.concatenate([g[keep], [1e-8, 1e-8, 1e8, 2e5]])
    q = np.concatenate([q[keep], [0.0, 40.0, 3e4, 5e3]])
    res = FUNCS[kind](g, q, tol=1e-10)
    assert np.all(res.bound <= 1e-9)
    for gi, qi, lv in zip(g, q, res.log_value, strict=True):
        lr = float(mp.log(series_mp(kind, float(gi), float(qi))))
        err = abs(lv - lr) if abs(lr) < 690 else abs(lv - lr) / abs(lr)
        assert err <= 1e-10, f"{kind} g={gi} q={qi}: error {err:.3g}"


def _exact_integer_sum(kind: str, g: float, q: float) -> float:
    """ln S by summing every integer term in double precision (log-sum-exp), as an independent
    reference for the strided walks (rounding ~ m ln g * 1e-16)."""
    from scipy.special import gammaln

    m = np.arange(1.0, g + 40.0 * np.sqrt(g) + 40.0 * np.sqrt(q) + 200.0)
    lh = -np.log(m) - q * q / (4.0 * m) if kind == "gauss" else np.log(m) - 1.5 * np.log(m * m + q * q)
    ell = m * np.log(g) - g - gammaln(m + 1.0) + lh
    top = ell.max()
    return float(top + np.log(np.sum(np.exp(ell - top))))


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_wide_peaks_against_the_exact_integer_sum(kind: str) -> None:
    """Peaks wide enough for the strided walk (g 5..4000, peak shifted by q from none to far):
    the trapezoidal sum on integer nodes stays within the tolerance of the integer sum. The
    stride margins were set on a grid (g = 10, 20, 50, ...; a/g = 0, 0.1, 1, 10, 100); these
    points are random."""
    rng = np.random.default_rng(7)
    g = 10 ** rng.uniform(np.log10(5.0), np.log10(4000.0), 120)
    q = np.sqrt(4.0 * g * 10 ** rng.uniform(-3.0, np.log10(300.0), 120))
    for tol in (1e-6, 1e-10):
        res = FUNCS[kind](g, q, tol=tol)
        for gi, qi, lv in zip(g, q, res.log_value, strict=True):
            ref = _exact_integer_sum(kind, gi, qi)
            err = abs(lv - ref) if abs(ref) < 690 else abs(lv - ref) / abs(ref)
            assert err <= tol + 1e-11, f"{kind} tol={tol} g={gi:.4g} q={qi:.4g}: error {err:.3g}"


def test_grazing_and_zero_g_limits() -> None:
    """theta -> 90 deg makes g -> 0: S -> 0, S/g -> h(1); no NaN anywhere, even at g = 1e-300."""
    g = np.array([0.0, 1e-300, 1e-12, 1e8, 1e8])
    q = np.array([3.0, 0.0, 1e3, 0.0, 1e5])
    for fn in FUNCS.values():
        for over_g in (False, True):
            r = fn(g, q, 1e-10, over_g=over_g)
            assert not np.any(np.isnan(r.value)) and not np.any(np.isnan(r.log_value))
            assert np.all(r.bound <= 1e-9)
    assert gaussian_series(0.0, 3.0).log_value == -np.inf
    assert gaussian_series(0.0, 3.0, over_g=True).log_value == pytest.approx(-9.0 / 4.0, abs=1e-15)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_grazing_with_a_long_correlation_length_against_mpmath(kind: str) -> None:
    """theta -> 90 deg with T >> sigma: g ~ 1e-27 and q ~ 5e3 (the sandpaper demo's multistart grid
    reaches them). The terms peak at m ~ 300, where the Poisson factor alone underflows and
    exp(-q^2/4m) alone overflows: the walk must never form them apart (it once returned NaN)."""
    g = np.array([1.439e-27, 6.8e-28, 1e-12, 1e-5, 0.3])
    q = np.array([5099.0, 3403.0, 1e3, 300.0, 2e3])
    for tol in (1e-10, 1e-15):
        res = FUNCS[kind](g, q, tol=tol)
        assert np.all(np.isfinite(res.log_value)) and np.all(res.n_terms < 2000)
        for gi, qi, lv in zip(g, q, res.log_value, strict=True):
            lr = float(mp.log(series_mp(kind, float(gi), float(qi))))
            assert abs(lv - lr) <= max(10 * tol, 1e-12) * max(1.0, abs(lr)), f"{kind} g={gi} q={qi} tol={tol}"


def test_a_cached_compiled_kernel_does_not_import_numba() -> None:
    """Commands pay neither numba's import nor its cache load once the ahead-of-time module is built
    (bench: cold-start table); before any series is evaluated nothing compiled is imported at all."""
    import subprocess

    from analysis.models.bk_series_compiled import module_path

    gaussian_series(1.0, 1.0)  # builds the module if this installation has none yet
    assert module_path().exists()
    code = ("import sys; import analysis.models as m; a = 'numba' in sys.modules; "
            "r = m.gaussian_series(1.0, 1.0); print(a, 'numba' in sys.modules, repr(float(r.value)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[2]).stdout.split()
    assert out[:2] == ["False", "False"]
    assert float(out[2]) == float(gaussian_series(1.0, 1.0).value)


def test_compiled_module_and_jit_dispatcher_agree() -> None:
    """The ahead-of-time module and numba's JIT dispatcher (the fallback) are compiled from the same
    functions: same values, term counts and methods on every regime."""
    from analysis.models import bk_series
    from analysis.models.bk_series_compiled import load_kernel
    from analysis.models.bk_series_kernel import series_kernel as jit

    aot = load_kernel()
    assert aot is not jit
    g, q = _sample(np.random.default_rng(12), 400)
    tabs, gh, mid = bk_series.kernel_tables(1e-10)
    for kernel_kind in (True, False):
        outs = []
        for kernel in (aot, jit):
            out = np.empty((3, g.size))
            nterms = np.empty(g.size, dtype=np.int64)
            quad = np.empty(g.size, dtype=np.bool_)
            assert kernel(kernel_kind, g, q, 1e-10, False, tabs, gh, mid, out, nterms, quad) == 0
            outs.append((out, nterms, quad))
        (o1, n1, q1), (o2, n2, q2) = outs
        assert np.array_equal(n1, n2) and np.array_equal(q1, q2)
        assert np.allclose(o1, o2, rtol=1e-15, atol=0.0)
    assert jit.targetoptions.get("nogil")  # the fallback releases the GIL
    assert type(jit._cache).__name__ != "NullCache"  # and caches its compiled code on disk


def test_jit_fallback_where_the_module_cannot_be_built(monkeypatch: pytest.MonkeyPatch,
                                                       tmp_path: Path) -> None:
    """No C compiler (a build that fails): a one-line warning naming the marker and numba's JIT
    kernel; no module is left in the cache folder."""
    from analysis.models import bk_series_compiled
    from analysis.models.bk_series_kernel import series_kernel as jit

    def no_compiler(cc: object) -> None:
        raise OSError("no C compiler")

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(bk_series_compiled, "_configure", no_compiler)
    with pytest.warns(UserWarning, match="ahead-of-time kernel unavailable.*no C compiler.*failed to retry"):
        kernel = bk_series_compiled.load_kernel()
    assert kernel is jit
    left = sorted(p.name.rsplit(".", 1)[-1] for p in tmp_path.glob(bk_series_compiled.PREFIX + "*"))
    assert left == ["failed", "lock"]  # the failure's marker and the build's lock file, no module


def test_any_input_layout_reaches_the_one_compiled_signature() -> None:
    """Read-only, broadcast and strided inputs are flattened to the one array type the kernel is
    compiled for (C-contiguous, writable), with the values of contiguous copies."""
    ro = np.geomspace(1e-3, 1e3, 7)
    ro.setflags(write=False)
    g, q = np.broadcast_arrays(ro[:, None], np.array([0.0, 2.0]))
    assert np.array_equal(exponential_series(ro, ro[::-1]).value,
                          exponential_series(ro.copy(), ro[::-1].copy()).value)
    assert np.array_equal(gaussian_series(g, q).value, gaussian_series(g.copy(), q.copy()).value)
    st = np.arange(12.0)[::3]
    assert np.array_equal(gaussian_series(st, 1.0).value, gaussian_series(st.copy(), 1.0).value)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_grouped_evaluation_does_not_depend_on_the_order(kind: str) -> None:
    """Calls of >= 256 points are evaluated grouped by ln g (the kernel visits the points through an
    index order and writes the results in place): every point's value, terms, method and bound are those
    of the same point evaluated alone in a small (ungrouped) call, whatever the order of the input; the
    Gauss-Hermite points (evaluated across the points in grouped calls, GH8) to within the rounding of
    their logs and exps (test_bk_series_gh_class.py), the same whatever the order."""
    rng = np.random.default_rng(21)
    g, q = _sample(rng, 1200, gmax_exp=8.0)
    g[::97] = 0.0  # g = 0 points take their own branch
    perm = rng.permutation(g.size)
    for tol in (1e-10, 1e-15):
        ref = [FUNCS[kind](g[i:i + 200], q[i:i + 200], tol) for i in range(0, g.size, 200)]
        big = FUNCS[kind](g, q, tol)
        shuffled = FUNCS[kind](g[perm], q[perm], tol)
        gh = np.concatenate([r.quadrature for r in ref])
        for field in ("log_value", "value", "n_terms", "quadrature", "bound"):
            small = np.concatenate([getattr(r, field) for r in ref])
            exact = ~gh if field in ("log_value", "value", "bound") else np.ones(g.size, bool)
            assert np.array_equal(getattr(big, field)[exact], small[exact]), field
            assert np.array_equal(getattr(shuffled, field), getattr(big, field)[perm]), field


def test_a_bad_value_anywhere_in_a_large_call_is_reported() -> None:
    """Every value is checked before any is evaluated, also where the call is grouped."""
    g = np.geomspace(1e-3, 1e3, 1000)
    q = np.ones_like(g)
    with pytest.raises(ValueError, match="g must be"):
        gaussian_series(np.concatenate([g, [np.nan]]), np.concatenate([q, [1.0]]))
    with pytest.raises(ValueError, match="vxy_t must be"):
        exponential_series(np.concatenate([g, [1.0]]), np.concatenate([q, [-1.0]]))


def test_walks_end_where_the_terms_underflow() -> None:
    """g = 1e-300: the terms after m = 2 are 0; the walk ends with its first block (m = 2 .. _BLOCK + 1)
    with a zero tail (it once ran on where two successive terms were both 0)."""
    from analysis.models.bk_series_kernel import _BLOCK

    for fn in FUNCS.values():
        r = fn(np.array([1e-300, 1e-200]), np.array([0.0, 2.0]), 1e-10)
        assert np.all(r.n_terms <= 1 + _BLOCK) and np.all(r.bound == 0.0)
        assert np.all(np.isfinite(r.log_value))


# --------------------------------------------------------------------------- the proven stride rule
def _mp_terms(kind: str, g: float, q: float, n: int) -> list:
    """t_1 .. t_n in mpmath (30 digits), from the equations (series_reference's summand)."""
    with mp.workdps(30):
        G, Q = mp.mpf(g), mp.mpf(q)
        pois = mp.exp(-G) * G  # e^-g g^m / m!, m = 1
        out = []
        for m in range(1, n + 1):
            h = mp.exp(-(Q * Q) / (4 * m)) / m if kind == "gauss" else m / (m * m + Q * Q) ** mp.mpf(1.5)
            out.append(pois * h)
            pois = pois * G / (m + 1)
        return out


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_aliasing_bound_holds_for_every_residue_class(kind: str) -> None:
    """The stride-h sum h sum_j t(r + j h) differs from S by at most the kernel's _alias bound
    (bk_series.py, step 3), for every residue class r, the cut at m = 1 included; mpmath sums on
    random (g, q, h) that nothing was tuned on (above the sums' own rounding, 1e-26 S). The bound is
    also not vacuous: the worst case is within a factor 1e3 of it."""
    from analysis.models.bk_series_kernel import _alias

    rng = np.random.default_rng(2027 if kind == "gauss" else 2028)
    worst = 0.0
    for _ in range(40):
        g = float(10 ** rng.uniform(np.log10(4.0), np.log10(150.0)))
        q = float(10 ** rng.uniform(-2.0, 1.0) * np.sqrt(g))
        h = int(rng.integers(2, 9))
        n = int(g + 20.0 * np.sqrt(g) + 60.0)
        t = _mp_terms(kind, g, q, n)
        with mp.workdps(30):
            s = mp.fsum(t)
            bound = _alias(kind == "gauss", g, float(np.log(g)), h)
            for r in range(h):
                err = float(abs(h * mp.fsum(t[m - 1] for m in range(r if r else h, n + 1, h)) - s))
                floor = 1e-26 * float(s)  # the 30-digit sums' own rounding
                assert err <= bound + floor, f"{kind} g={g:.4g} q={q:.4g} h={h} r={r}: {err:.3g}"
                if err > floor:
                    worst = max(worst, err / bound)
    assert worst > 1e-3


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_strides_near_the_cut_meet_the_tolerance_against_mpmath(kind: str) -> None:
    """Wide peaks whose left tail reaches m = 1 (g 30..90, q small), where only the proven rule
    strides: error <= tol against mpmath at tol 1e-6 and 1e-10, and at most 40 terms from g = 45 on
    (the exact walk, which the measured rule leaves to some of these points, takes 69-111), so the
    rule is exercised. Seeds of no other test."""
    rng = np.random.default_rng(303 if kind == "gauss" else 304)
    g = 10 ** rng.uniform(np.log10(30.0), np.log10(90.0), 14)
    q = np.sqrt(g) * 10 ** rng.uniform(-2.0, 0.0, 14)
    ref = np.array([float(mp.log(series_mp(kind, float(a), float(b)))) for a, b in zip(g, q, strict=True)])
    for tol in (1e-6, 1e-10):
        res = FUNCS[kind](g, q, tol=tol)
        err = np.abs(res.log_value - ref)
        assert err.max() <= tol, f"{kind} tol={tol}: max error {err.max():.3g}"
        assert np.all(res.bound <= tol)
        assert res.n_terms[g >= 45.0].max() < 40  # the exact walk: 69-111 terms at some of them


@pytest.mark.parametrize(("g", "q", "tol"), [(18.545105729576953, 14.94788274009907, 1e-10),
                                             (21.67865068830465, 15.390732641746645, 1e-12)])
def test_small_strides_that_missed_the_tolerance(g: float, q: float, tol: float) -> None:
    """Two points where the measured stride rule took h = 2 and missed the tolerance (errors 1.09 tol
    and 1.99 tol against mpmath before it was restricted to h >= 4, found by a dense scan)."""
    lr = float(mp.log(series_mp("gauss", g, q)))
    res = gaussian_series(g, q, tol=tol)
    assert abs(float(res.log_value) - lr) <= tol


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_dense_small_stride_region_meets_1e12(kind: str) -> None:
    """2000 random points (a seed no rule was set on) where a peak of width ~4-6 meets a moderate q,
    the region of those misses: every error at tol 1e-12 within the tolerance of the exact integer
    sum (double precision, ~3e-14 of rounding at these g). At 1e-12 and g <= 30 these points all take
    the exact walk (the guard of rule (a)'s h >= 4 restriction); the next test covers rule (b)."""
    _dense_against_integer_sum(kind, 2029 if kind == "gauss" else 2030, (16.0, 30.0), (12.0, 18.0), 1e-12)


def _dense_against_integer_sum(kind: str, seed: int, g_range: tuple, q_range: tuple, tol: float):
    """2000 uniform (g, q) points of `seed`: every error within tol of the exact integer sum (double
    precision, ~3e-14 of rounding at these g); returns the result."""
    rng = np.random.default_rng(seed)
    g = rng.uniform(*g_range, 2000)
    q = rng.uniform(*q_range, 2000)
    res = FUNCS[kind](g, q, tol=tol)
    ref = np.array([_exact_integer_sum(kind, a, b) for a, b in zip(g, q, strict=True)])
    err = np.abs(res.log_value - ref)
    i = int(err.argmax())
    assert err[i] <= tol + 5e-14, f"max error {err[i]:.3g} at g={g[i]:.6g} q={q[i]:.6g}"
    return res


def test_the_aliasing_bound_allows_stride_four() -> None:
    """cos(2 pi/4) = 6e-17 > 0 (review finding 1): before the cap e^(g c) ln g on J(c) the c > 0
    branch's 2/(g c) term made the h = 4 bound ~7e-3 at g = 40, so rule (b) never took stride 4.
    Now it is of the size of h = 3's (the k = 2 term at cos(pi) adds one more), and the bound is
    continuous at c = 0."""
    from analysis.models.bk_series_kernel import _alias, _alias_b

    for gauss in (True, False):
        lng = float(np.log(40.0))
        assert _alias(gauss, 40.0, lng, 4) <= 2.0 * _alias(gauss, 40.0, lng, 3)
        assert _alias(gauss, 40.0, lng, 4) < 1e-14
        eg = float(np.exp(-40.0))
        at0, above = _alias_b(gauss, 40.0, lng, eg, 0.0), _alias_b(gauss, 40.0, lng, eg, 1e-15)
        assert abs(above - at0) <= 1e-12 * at0


@pytest.mark.parametrize(("kind", "g", "q"), [
    ("gauss", 35.148182281233694, 0.23530394412896707), ("gauss", 34.759650213778855, 2.5584650179848167),
    ("gauss", 37.5140604960537, 0.4566626307096163), ("exp", 45.87304074514523, 0.4166880800911693),
    ("exp", 37.397138268949476, 1.6141971163011597), ("exp", 45.2062643544271, 6.437066042168257)])
def test_points_where_the_proven_rule_takes_stride_four(kind: str, g: float, q: float) -> None:
    """Points of a random sample (g 30..90, q = sqrt(g) 10^[-2, 0]) where rule (b) now strides by 4
    (the stride 3 all the old code could take there needed 27-30 terms, stride 4 20-23 before the
    walks summed whole blocks), error <= tol against mpmath at tol 1e-10."""
    from analysis.models.bk_series import _tables
    from analysis.models.bk_series_kernel import _BLOCK, _d2, _peak_m, _stride

    tol = 1e-10
    gauss = kind == "gauss"
    tabs = _tables()[0]
    p = q * q / 4.0 if gauss else q * q
    lng = float(np.log(g))
    m0 = _peak_m(gauss, g, lng, p)  # _one's peak and width
    w = min(1.0 / np.sqrt(-_d2(gauss, m0, p)), 4.0 * np.sqrt(m0 + 1.0))
    rows = (tabs[0], tabs[1]) if gauss else (tabs[2], tabs[3])
    hw, hstride, _ = _stride(gauss, g, lng, p, int(m0 + 0.5), w, tol, *rows, tabs[4],
                             float(np.log(8.0 / tol)), float(np.log(16.0 / tol)))
    assert (hw, hstride) == (4, 1)
    res = FUNCS[kind](g, q, tol=tol)
    assert int(res.n_terms) <= 23 + 2 * (_BLOCK - 1)
    assert abs(float(res.log_value) - float(mp.log(series_mp(kind, g, q)))) <= 1e-10
    assert float(res.bound) <= 1e-10


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_strided_bounds_stay_within_the_tolerance(kind: str) -> None:
    """The reported bound is <= tol by construction (review finding 2): each strided tail stops at
    3/8 tol, the aliasing is <= tol/4. With tails at tol/2 it reached 1.25 tol in principle; on this
    sample (a seed of no other test) 37 of 20000 gauss points at tol 1e-6 reported up to 1.06 tol.
    Four of them, and the reviewer's g = 52.94, q = 1.163, are also checked against mpmath."""
    rng = np.random.default_rng(77)
    for tol in (1e-6, 1e-10):
        g = 10 ** rng.uniform(np.log10(30.0), np.log10(90.0), 20000)
        q = np.sqrt(g) * 10 ** rng.uniform(-2.0, 0.3, 20000)
        res = FUNCS[kind](g, q, tol=tol)
        assert res.bound.max() <= tol, f"{kind} tol={tol}: bound {res.bound.max() / tol:.4f} tol"
    if kind == "gauss":
        g = np.array([73.2115548648258, 36.93714085240918, 52.9145759231325, 52.94])
        q = np.array([17.019548792595646, 4.341216719862633, 0.1878770158623043, 1.163])
        res = gaussian_series(g, q, tol=1e-6)  # the old bounds: 1.037, 1.015, 1.017, 1.010 tol
        ref = np.array([float(mp.log(series_mp("gauss", float(a), float(b))))
                        for a, b in zip(g, q, strict=True)])
        assert np.all(res.bound <= 1e-6)
        assert np.abs(res.log_value - ref).max() <= 1e-6


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_dense_proven_stride_region_meets_1e10(kind: str) -> None:
    """Review finding 3: 2000 random points (seeds of no other test) at g 28-45, q 0-18, tol 1e-10,
    where the proven rule (b) takes h = 3-5 (a replay of _one's branches on this sample: 1061 gauss
    and 1003 exp points, beside 428 gauss points of rule (a) at h = 4 and the exact walk): every
    error within the tolerance of the exact integer sum (double precision, ~3e-14 of rounding), every
    bound <= tol, and the strided walks (< 40 terms; the exact walk takes 65-80 here) are exercised."""
    seed = 4101 if kind == "gauss" else 4102
    res = _dense_against_integer_sum(kind, seed, (28.0, 45.0), (0.0, 18.0), 1e-10)
    assert res.bound.max() <= 1e-10
    assert np.mean(res.n_terms < 40) >= 0.4


def test_table_views_refuse_strided_arrays() -> None:
    """The kernel's carray views read an array's data pointer: an array that is not C-contiguous
    is a typing error, not a silent read of the wrong memory (review finding 6)."""
    from numba import carray, errors, njit

    from analysis.models.bk_series_kernel import _data

    @njit
    def second(a: np.ndarray) -> float:
        return carray(_data(a), a.size)[1]

    x = np.arange(10.0)
    assert second(x) == 1.0
    with pytest.raises(errors.TypingError):
        second(x[::2])


def test_vectorised_peak_starts_equal_the_scalar_ones() -> None:
    """series_kernel's pre-pass (_peaks: the gauss peak's Winitzki start for every point in one
    vectorised loop, logs by vexp.slog) gives _peak_m's scalar value (libm logs) to rounding, where
    _peak_m uses it (1e-4 <= x = 2 p/g^2 <= 1e250), on a sample that spans that range."""
    from analysis.models.bk_series_kernel import _peak_m, _peaks

    rng = np.random.default_rng(31)
    g = 10 ** rng.uniform(-8.0, 8.0, 20000)
    q = np.sqrt(g * g * 10 ** rng.uniform(-5.0, 12.0, 20000))
    out = np.empty(g.size)
    _peaks(g, q, out, g.size)
    p = q * q / 4.0
    x = 2.0 * p / (g * g)
    used = (x >= 1e-4) & (x <= 1e250)
    assert used.sum() > 15000
    ref = np.array([_peak_m(True, a, float(np.log(a)), b) for a, b in zip(g[used], p[used], strict=True)])
    assert np.all(np.abs(out[used] / ref - 1.0) <= 1e-14)
    # and the kernel's entry point takes them: m0w >= 1 is returned as it is
    assert _peak_m(True, 5.0, float(np.log(5.0)), 40.0, 7.25) == 7.25


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_every_call_size_gives_the_pointwise_values(kind: str) -> None:
    """Calls of 1..40 points (16 = the walks' block) equal the same points evaluated one at a time:
    the kernel's block buffers are raw views (no reference count) and must outlive every array the
    call allocates later (a call of 16 points once read its ln g buffer through them: NaN and wrong
    values at sigma = 5 um, T = 10 um, lambda = 0.55 um, theta 0-75 deg)."""
    k = 2.0 * np.pi / 0.55
    th = np.radians(np.arange(0.0, 76.0, 5.0))
    rng = np.random.default_rng(41)
    g, q = _sample(rng, 24)
    g = np.concatenate([(2 * k * 5.0 * np.cos(th)) ** 2, g])
    q = np.concatenate([2 * k * 10.0 * np.sin(th), q])
    one = np.array([FUNCS[kind](g[i:i + 1], q[i:i + 1], tol=1e-15).log_value[0] for i in range(g.size)])
    for n in range(1, g.size + 1):
        got = FUNCS[kind](g[:n], q[:n], tol=1e-15).log_value
        assert np.array_equal(got, one[:n]), f"{kind}: a call of {n} points"


def test_terms_decreasing_from_one_across_the_points_against_mpmath() -> None:
    """The class whose terms decrease from m = 1 is summed across the points (_first_class: the
    walk's first block, m = 2 .. 9, its tail test, then m = 10 .. 25 for the points that failed it);
    points whose tail test fails there too (g near 4 at tight tolerances) fall back to the walk. All
    within the tolerance of mpmath, in one call of 300 points (grouped)."""
    rng = np.random.default_rng(53)
    g = np.concatenate([10 ** rng.uniform(-6.0, 0.0, 200), rng.uniform(2.0, 3.9, 100)])
    q = 10 ** rng.uniform(-3.0, -0.5, g.size)
    for tol in (1e-10, 1e-15):
        res = gaussian_series(g, q, tol=tol)
        n = res.n_terms
        assert np.any(n == 9) and np.any(n == 25), tol
        assert set(np.unique(n[n <= 25])) <= {9, 25}, tol
        sel = np.concatenate([np.flatnonzero(n == k)[:6] for k in (9, 25)] + [np.flatnonzero(n > 25)[:6]])
        ref = np.array([float(mp.log(series_mp("gauss", float(g[i]), float(q[i])))) for i in sel])
        assert np.all(np.abs(res.log_value[sel] - ref) <= max(tol, 1e-13)), tol
        assert np.all(res.bound <= tol)
