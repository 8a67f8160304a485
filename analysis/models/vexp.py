"""A vectorisable exp and log for the compiled B-K series kernel (bk_series_kernel.py):
``vexp(x, out, n)`` sets out[i] = exp(x[i]) for i < n in a loop that LLVM turns into AVX2 code;
``vlog(x, out, n)`` likewise ln x[i] (fdlibm's log, below; ``slog`` its inlined scalar form for the
kernel's own vector loops: in scalar code libm's log is faster, 20 against 32 ns chained).

Why it exists: numba's ``math.exp`` is a call into libm (glibc), one scalar call per element that
blocks vectorisation of any loop around it, and the llvmlite wheels from pip are built without
Intel's SVML (``numba -s``: "SVML Operational: False"), so numba has no vector exp to call instead.
On this project's machine (AMD EPYC, znver3, AVX2) np.exp costs 5.2-9.2 ns per float64 (quiet to
busy), libm's exp in a numba loop ~8.4 ns (the lead's measurement), and this loop 1.5-1.9 ns on 20000
floats (best of 200 calls; ~2 ns per element in the kernel's blocks of 16, perf);
bench/results/series.md measures the kernel built on it.

Method (Cody-Waite): x = k ln 2 + r with k = round(x / ln 2) from the 1.5 * 2^52 shifter (adding it
rounds to an integer held in the low bits of the sum, read back as an int64 through a bit cast),
r = (x - k ln2_hi) - k ln2_lo with fdlibm's split of ln 2 (ln2_hi has 32 significant bits, so k ln2_hi
is exact for |k| < 2^20 and the first subtraction is exact), |r| <= ln(2)/2 + 1e-13; exp(r) =
1 + r + r^2 q(r) with q a degree-9 polynomial fitted to (e^r - 1 - r)/r^2 on that interval
(mpmath's chebyfit at 40 digits, the coefficients as doubles: relative error of the polynomial
1.6e-17 in exact arithmetic; S10: it replaced the degree-13 Taylor polynomial, whose truncation was
4.2e-18, at the same measured accuracy and one level of Estrin's scheme less: the series kernel -4 %
on the mixed sample, AOT, 60 interleaved rounds), by Estrin's scheme (depth 4 instead of Horner's 9:
a block of 16 is latency-bound), summed as 1 + (r + the rest) so that the one rounding at the scale
of 1 comes last (2.2e-16 measured; 4.4e-16 when 1 + r came first); and 2^k as
2^k1 2^k2 with k1 = k >> 1, k2 = k - k1, both built from their exponent bits, so that results in the
subnormal range (x < -708.4) are rounded once from p 2^k1 (exact) and stay within one unit in the
last place. ``fastmath={"contract"}`` lets LLVM fuse the polynomial's multiply-adds (one rounding
each instead of two).

Ends: x is clamped to [-746, 710] before the reduction: exp(x <= -745.14) = 0 exactly (the product
rounds to 0; -inf included), exp(x >= 709.79) = inf (2^512 2^512 overflows), exp(0) = 1 exactly
(k = 0, r = 0, p = 1). NaN stays NaN. tests/models/test_bk_series_vexp.py measures the error against np.exp
over the whole argument range and against mpmath (max relative error 2.2e-16 measured, 4e-16 asserted,
where the result is a normal double; at most one subnormal unit below), and vlog's against np.log
(at most one unit in the last place on 3 million arguments) and mpmath (2.3e-16 asserted)."""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

_LOG2E = 1.4426950408889634
_SHIFTER = 6755399441055744.0  # 1.5 * 2^52: x + shifter rounds x to an integer in the low bits
_SHIFTER_BITS = 0x4338000000000000  # its bit pattern
_LN2_HI = 6.93147180369123816490e-01  # fdlibm: 0x3fe62e42fee00000 (32 significant bits)
_LN2_LO = 1.90821492927058770002e-10
_X_MIN = -746.0  # exp(-746) < 2^-1075: rounds to 0
_X_MAX = 710.0  # exp(710) > DBL_MAX: overflows to inf
# q(r) = (e^r - 1 - r) / r^2 on |r| <= ln(2)/2 + 1e-12, degree 9 (mpmath.chebyfit, 40 digits)
_Q0 = 0.5000000000000001
_Q1 = 0.16666666666666669
_Q2 = 0.041666666666624164
_Q3 = 0.008333333333330065
_Q4 = 0.0013888888917196719
_Q5 = 0.00019841269863040545
_Q6 = 2.4801521322368692e-05
_Q7 = 2.7557268480310024e-06
_Q8 = 2.7620075879983727e-07
_Q9 = 2.5100375832561512e-08


@intrinsic
def _bits(typingctx, x):  # noqa: ANN001, ANN202 (a numba intrinsic: typing and code generation)
    """The bit pattern of a float64 as an int64 (a bit cast, free in vector code)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _from_bits(typingctx, i):  # noqa: ANN001, ANN202
    """The float64 whose bit pattern is the int64 i."""
    if i != types.int64:
        return None

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def vexp(x: np.ndarray, out: np.ndarray, n: int) -> None:
    """out[i] = exp(x[i]) for i < n (relative error <= 4e-16 where the result is normal; exactly
    0 for x <= -745.14, inf for x >= 709.79, 1 at 0). Keep n a run-time value (not a constant the
    loop could be unrolled for): the loop is vectorised, not the unrolled copies."""
    for i in range(n):
        xi = x[i]
        xi = _X_MIN if xi < _X_MIN else xi  # NaN passes both tests unchanged
        xi = _X_MAX if xi > _X_MAX else xi
        kk = xi * _LOG2E + _SHIFTER
        k = kk - _SHIFTER
        r = (xi - k * _LN2_HI) - k * _LN2_LO
        # Estrin's scheme (depth 4 instead of Horner's 9: a block of 8-16 is latency-bound)
        r2 = r * r
        r4 = r2 * r2
        a1 = _Q0 + r * _Q1
        a2 = _Q2 + r * _Q3
        a3 = _Q4 + r * _Q5
        a4 = _Q6 + r * _Q7
        a5 = _Q8 + r * _Q9
        qq = (a1 + a2 * r2) + r4 * ((a3 + a4 * r2) + r4 * a5)
        # 1 + (r + the rest): the one rounding at the scale of 1 comes last
        p = 1.0 + (r + r2 * qq)
        ki = _bits(kk) - _SHIFTER_BITS
        k1 = ki >> 1
        k2 = ki - k1
        out[i] = (p * _from_bits((k1 + 1023) << 52)) * _from_bits((k2 + 1023) << 52)


# ln for the same kernel (SERIES7): fdlibm's __ieee754_log (as musl's log.c before 2018), branch-free
# so that LLVM vectorises a loop around it. x = 2^k (1 + f) with 1 + f in [sqrt(2)/2, sqrt(2)),
# s = f / (2 + f), ln(1 + f) = 2 atanh(s) = f - f^2/2 + s (f^2/2 + R(s^2)), R fdlibm's degree-14
# minimax polynomial (|error| < 2^-58.45); k ln 2 from fdlibm's split (k ln2_hi exact). fdlibm states
# an error below one unit in the last place. k becomes a double through the shifter's bits (no int64
# to double conversion, which AVX2 lacks). Subnormal x are scaled by 2^54 first (a select).
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_TWO54 = 18014398509481984.0
_TINY = 2.2250738585072014e-308  # the smallest normal double
_SQRT_HALF_HI = 0x3FE6A09E  # the high word of sqrt(2)/2
_ONE_HI = 0x3FF00000


@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def slog(x: float) -> float:
    """ln x (relative error within about one unit in the last place, fdlibm's; -inf at 0, inf at
    inf, NaN below 0 and at NaN), without a libm call: inlined, it vectorises inside a loop (vlog)
    and in scalar code it saves the call and the spills of every register around it."""
    sub = x < _TINY
    xs = x * _TWO54 if sub else x
    ix = _bits(xs) + ((_ONE_HI - _SQRT_HALF_HI) << 32)
    k = (ix >> 52) - (1023 + 54 if sub else 1023)
    xm = _from_bits((ix & 0x000FFFFFFFFFFFFF) + (_SQRT_HALF_HI << 32))
    dk = _from_bits(_SHIFTER_BITS + k) - _SHIFTER
    f = xm - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
    t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    r = s * (hfsq + (t2 + t1)) + dk * _LN2_LO - hfsq + f + dk * _LN2_HI
    if not (x > 0.0 and x < np.inf):  # the ends, as selects: -inf at 0, x at inf, NaN below 0
        r = -np.inf if x == 0.0 else (x if x > 0.0 else np.nan)
    return r


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def vlog(x: np.ndarray, out: np.ndarray, n: int) -> None:
    """out[i] = ln x[i] for i < n (slog's accuracy and ends), in a loop that LLVM vectorises."""
    for i in range(n):
        out[i] = slog(x[i])
