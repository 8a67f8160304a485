"""Compiled (numba) per-point kernel of the B-K diffuse series; the algorithm is described in
bk_series.py. Imported (lazily, so that commands that evaluate no series never import numba) only
by bk_series_compiled.py, which compiles ``series_kernel`` ahead of time into an extension module
(built once per installation, loaded without numba), and falls back to this module's JIT
dispatcher, whose code is cached on disk (``cache=True``), where that module cannot be built
(bench/results/series.md gives the times).

All functions but ``series_kernel`` work on one point (g, p) at a time, with p = q^2/4 (gauss) or
q^2 (exp), and return ln(S/g) (the walks, the quadrature and ``_one`` as (a, r) with ln(S/g) = a +
ln r: ``series_kernel`` takes the logs of a call in one vlog). ``gauss`` selects the correlation:
True for Eq. 1, False for the exponential one. Tables (ln m!, ln m, 1/m) and the Gauss-Hermite rules
are passed in as arrays so that the cached machine code does not embed them. ``_one``, ``_stride``,
``_walk`` (two call sites: strided, and exact with h = 1 a constant) and ``_quadrature``, which take
those arrays, are inlined into ``series_kernel`` (``inline="always"``): a call that passes arrays to
a compiled function that is not inlined increments and decrements each array's reference count
(atomic operations; perf showed NRT_incref/NRT_decref in ~6 % of the samples), and series_kernel
hands the arrays on as ``carray`` views of their data pointers, which carry no reference count
(SERIES4).

Per-point cost (issue 10 item 4, gauss, tol 1e-10, 20000 mixed points, JIT, CPU ns per point, best
of interleaved rounds on a shared machine). SERIES5: 322 -> 290 from the walks' stop tests as one
rising/falling branch per term, l'' alone (``_d2``) where only the peak's width is needed, and large
calls evaluated grouped by ln g so that the branches predict. SERIES6: the walks in blocks with a
vectorised exp (vexp.py; pip's llvmlite has no SVML, so every math.exp is a scalar libm call that
keeps its loop scalar): each side of a walk computes the next 16 terms' exponents from the tables
(``_fill``: affine, unsigned indices and the kind tested outside the loops, so that LLVM vectorises
them; the AOT module is built for the host CPU, AVX2 + FMA), exponentiates them in one vexp call,
sums them in four running sums (``_bsum``) and tests the tail once per block; Gauss-Hermite's nodes
likewise, and the call's values exp(ln S) in one vexp at the end. bench/results/series.md (final run,
JIT against the kernel of 138d2ab): 309 -> 247 ns per point at tol 1e-10 (-20 %), 370 -> 262 at 1e-15
(-29 %). Steps, interleaved against the step before: the blocks -14 % on the mixed sample (peak class
-25 %, the points whose terms decrease from m = 1 +17 %: ~6 terms needed, 16 summed; first blocks of
4 or 8 were no faster), Gauss-Hermite's nodes in blocks -6 % of that class, log for log1p in
_peak_m -4 % of the peak class, the values by vexp -4 % (-15 % for the m = 1 class). Blocks of 8
were 5 % slower than 16, blocks of 32 slower too; strided walks in blocks of 4 or 8 slower than 16.
The first trials (blocks of 8, Horner's degree-13 polynomial, the fill loop scalar because of
numba's negative-index wraparound select and a branch on the kind inside it) were no faster than
the scalar walks: the vector loops, Estrin's scheme (a block is latency-bound) and the four sums
made the difference. Also measured: one call site of _walk for both strides (in a loop) compiled in
13.5 instead of 21 s CPU (JIT) but ran 4 % slower; two are kept.
SERIES7 (AOT modules of each step, built for the host like bk_series_compiled's; 150 interleaved
rounds, both orders, with glibc's malloc thresholds fixed: calls of different sizes in turn
otherwise made glibc hand the kernel's temporaries back to the OS between calls, and the page faults
moved the per-class times by up to 50 %): libm's log was the one transcendental left per point on
every path (ln g, the walks' and the quadrature's final ln(s h)) and two more in _peak_m. Now ln g
and the final logs are taken for the whole call at once (vexp.vlog, fdlibm's log branch-free, 2.5 ns
per element against ~20 ns for a libm call), the gauss peak's start for every point in one
vectorised pre-pass (_peaks), _stride's acos only where the stride can reach 4, and a peak walk's
first block on each side sized from its width (_first_block: about sqrt(2 D) w / h members, in
vectors of 4; the stop test is the walk's own, so the bound is unchanged): mixed sample 236-241 ->
207-209 ns per point (-12 to -14 %), peak class 329-335 -> 271-275 (-18 %, 36.6 -> 33.0 terms),
Gauss-Hermite 293-295 -> 280-284 (-4 %), the m = 1 class unchanged (104-105: the pre-pass costs it
~7 ns, the batched logs save as much). Then, in grouped calls, the m = 1 class across the points
(_first_class: its walk's first block for up to 512 points at a time, one vexp per m, the walk's
tail test per point, every operation the walk's so that the bits are the same; small calls walk:
with eight buffers a call of 18 points was 30 % slower) and the grouped order as indices only,
results written in place (no copies of the inputs, no output buffers): that class 110-116 -> 80 ns
(-27 %), the others within +-3 %, the mixed sample 223 -> 219 ns with malloc's thresholds fixed and
289 -> 226 ns (-22 %) without (1.1 MB fewer temporaries per 20000-point call to fault in; gathering
the inputs into copies again was slower in both); 18-point calls 233 -> 236 ns per point (the kernel
of 0a52244: 243). Tried and not kept (SERIES7): Gauss-Hermite's node exponents in a branch-free loop
with slog (the JIT vectorised it, -11 % of that class; the AOT module left the 6-8-node loop scalar,
where slog is slower than libm: a chained slog 32 ns, libm 20; +29 %); the walks' reference term's
log batched as c ln(m/g) and Gauss-Hermite's reference from node 0 (no gain); the first block of the
m = 1 class sized from ln(t_m/t_1) (a count over 16 terms; no gain, the class's block costs little
per term left out); rule (a)'s acos by a table of cos(2 pi/h) (no gain measurable); _l_real inlined
(none); every later block sized by the expected count too (none beyond the first block's).
PEAK8 (the peak class: terms rising from m = 1, walked exactly or strided; 8269 of the 20000 mixed
points, ~60 % of the time). Its budget (JIT, 9 interleaved rounds, variants of the kernel of bbbc1f3
cut short; that run's peak class 283 ns per point): series_kernel's own per-point work without _one
(checks, ln g, grouping, _peaks, the final vlog and vexp) 35 ns; _one's setup before _stride
(_peak_m, _d2, two square roots, two divisions) 19 ns; _stride 35 ns (44 on the strided band, where
rule (a)'s table reads at mc and acos are; 116 on w 5-6, where rule (b)'s gate passed at g >~ 27 and
its _l_real, logs, acos and exps never gave a stride); the walks 195 ns (69 %) for 33 terms, 25.6
with a tail test after every term (_BLOCK = 1: the blocks' overshoot is 22 % of the terms); the
start term ~7 ns of that. perf of the module on the strided band: vexp 15 % of the samples, the
strided fill (scalar: LLVM does not vectorise the table reads at stride h) ~15 %, _l_real 5.6 %,
acos 5.4 %. Kept (JIT, 21 interleaved rounds each against the step before, CPU ns per point): an
exact walk's left side sums its rest down to m = 1 in one block where it fits (a side that stopped
at m = 2 or 3 without passing its test took a block for the last term or two) and rule (b) is
skipped where its own lower bound e^-g A0 (_LN_A0) exceeds tol/8 of the estimate (the same strides,
the same results): peak class 281 -> 266, peaks at mc <= 8 188 -> 163, w 5-6 459 -> 413, mixed
207 -> 200; the widths for the whole call in one vectorised loop (_widths, the same bits): peak
class 265 -> 243, mixed 200 -> 191, the m = 1 class +4 % (71 -> 74: it pays the pre-pass). Tried and
not kept (JIT, against the step before): first blocks sized for the peak's skew (right zl w + l3
zl^2 w^4/6, left zl w or that much less; mc <= 8 from sqrt(m0)): 26.0 -> 24.0 terms at mc <= 8 and no
faster (a block costs nearly the same for 8 or 16 members), strided walks +4 % (25.4 -> 26.5 terms);
first blocks of up to 32 (buffers of 32): exact peaks of w 3-4 -5 %, the rest within +-2 %, strided
+4 %; both sides' first blocks filled into one buffer and exponentiated by one vexp call (the same
bits): peak class +3 %, JIT compile 69 s instead of 31; rule (a)'s acos by fdlibm's rational form
inlined (2.2e-16): strided band +0.3 %, as SERIES7 found with a table; the strided fill's 1/m
as a division instead of the invm table read at stride h (the same bits): +11 % on the strided band
and +11-20 % on the exact walks too, whose loop had not changed. All of PEAK8, AOT modules (host
CPU) of bbbc1f3 and of this kernel, interleaved, 41 and 61 rounds in both orders: peak class 263 ->
241 and 270 -> 248 ns per point (-8 %; every width band -7 to -14 %), the m = 1 class 75 -> 77 and
75 -> 79 (+3 to +5 %: the widths' pre-pass), Gauss-Hermite within +-0.5 %, mixed 203 -> 194 and
206 -> 204 (-1 to -4 %; 36-38 np.exp-equivalents): issue 10's 30 is not reached by this class's
per-point work alone.
Tried earlier and not kept: a degree-8 Taylor polynomial for the small ratio arguments, an exp with its own
64-entry table, the tables interleaved per m (SERIES5); blocks of 8 with a fixed trip count, which
LLVM unrolled and left scalar (SERIES4).
GH8 (issue 10 item 4, the Gauss-Hermite class). Where a quadrature point's time went (JIT, each step
alone over the 3087 Gauss-Hermite points of the mixed sample, CPU ns per point, on a busy machine, so
upper bounds; the whole kernel 422 there): the start (_peak_m, _d2, sqrt) 22, _dl's log 12,
_newton_u's exp 13, _d2 + sqrt + _c3 6, the rule and lo_edge 10, l(m*) 20, the nodes' _l_real 168
(7.2 nodes, ~23 ns each: two or three divisions, the branches and libm's log, scalar), their vexp and
sum 57 (a call on 6-8 elements), the bound's exp 3. So in grouped calls the class is now evaluated
across the points (_gh_class, _gh_chunk): the candidates by _one's tests, their Newton step, width,
c3, rule and lo_edge test in vector loops (vlog and vexp for the log and exp), then the accepted
points sorted by rule and the nodes with the node index outer and the points of one rule inner, on
_l_real's two forms made branch-free (_l_real_bf: both computed, one selected; 7 ns per element
vectorised against 15-23 scalar), one vexp per node over the points. Results within the rounding of
_one's (|d ln S| <= 4.5e-16 |ln S| on the mixed and engine samples, gauss, tol 1e-6..1e-15); the same
nodes, method and bounds. The kind is a constant inside the loops and
offset indices unsigned: a branch on the kind, and numba's wraparound select of a signed offset
index, each kept the loops scalar (the first version: 316 ns per point in the class pass, then 173,
then 107). The class pass's own budget (JIT, CPU ns per Gauss-Hermite point): the scan 1.5, the
buffers 14, the tests, Newton step and rule 15, the sort, gather, l(m*), bound and results 25, the
nodes 56 (7.7 per node). Interleaved against the kernel before (JIT, 15 rounds, CPU ns per point):
Gauss-Hermite class 271 -> 140 (-48 %), mixed sample 202 -> 185 (-8 %), the other classes unchanged
within the noise; the AOT modules (best of 150 interleaved rounds, both orders): Gauss-Hermite class
250-281 -> 137-150, mixed sample 193-210 -> 181-197 (35-36 exp-equivalents against 37.5-38.4), the
m = 1 and peak classes within +-4 % (their order in the rounds moved them as much). The pass is for the
Gaussian correlation only: with a copy for the exponential one (the kind a constant in each) the
ahead-of-time build took 75.5 s CPU against 33.4 before, without it 55.2 (one build at a time); built
side by side by analysis.prebuild, 38.3 against 40.0 s, and the fit solver's gauss form 66.1 against
58.6 s (exp form 49.9 against 51.0): upper bounds on a shared machine. The exponential correlation's
quadrature points stay with _one, bit for bit as before. Tried and not kept (GH8): _one's window test
(m0 + 16 w > _STRIDE_MAX) in the scalar scan instead of _gh_chunk's vector loop (the peak class's
points with m0 >= 1564 ride through the vector steps and are rejected there): no change of the peak
class measurable, the Gauss-Hermite class +5 ns per point; again after PEAK8's merge, with _widths'
width (_one's own decision, no extra work): the same. Merged with PEAK8 (AOT, 150 interleaved rounds,
both orders, glibc's malloc thresholds fixed, CPU ns per point, main's kernel -> this one): mixed
sample 182-192 -> 169-175 (35.2-37.2 -> 32.9-33.9 exp-equivalents), Gauss-Hermite class 252-258 ->
139-142, the m = 1 class 75-77 -> 78-80 and the peak class 231-238 -> 236-245 (+2-4 % in every run,
not explained: the scan costs ~2 ns per point, its rejected candidates less, see above).
S10 (issue 10 item 4: 33.1 np.exp-equivalents against the target of 30). The m = 1 class needs 5.7
terms on average (87 % of its mixed points pass the walk's tail test after 8 terms, 98 % after 16, at
tol 1e-10) and summed 16: its first block across the points is now 8 terms (m = 2 .. 9), then 16 more
for the points that failed (compacted), and the walk's first block from mc = 1 is 8 as well, so that
small calls keep the same bits. Its members and the Gauss-Hermite scan's candidates are collected
without a branch on the test (the scan's superset test, vectorisable, replaces a _peak_m call per
point); _peaks and _widths run, in grouped calls, only at the points the m = 1 class did not finish
(gathered, _SCAN at a time); the visiting order is sorted over the points left (those done go to a
last group, not visited). Steps (JIT, 11 interleaved rounds, CPU ns per point, mixed sample): the
two blocks: m = 1 class 78 -> 66; the collection and the scan: mixed -9 % against the kernel before;
_peaks restricted: m = 1 class 68 -> 56; the order: mixed -12 to -14 %. All of S10, AOT modules
(host CPU) of 19fdcf6 and of this kernel, 40-60 interleaved rounds in both orders, glibc's malloc
thresholds fixed: mixed 170-183 -> 152-163 ns (-11 to -12 %; 29.3-29.9 np.exp-equivalents), the m =
1 class 76-80 -> 55-58 (-27 %), the peak class within +-1 %, Gauss-Hermite +5 to +7 % (it pays the
gather of _peaks' inputs and the collection passes). The collection without a branch was kept from
the step that also replaced the scan's _peak_m call; measured alone later (a micro-benchmark of the
loop on the mixed sample's random order) it cost 3.0 ns per point against 2.4 with the branch, so it
buys nothing by itself. Then the call's own temporaries of its
size: ln g, the peaks' starts and their widths are kept in the rows of out (each point's results
replace them after their last read) and the visiting order in int32, 660 -> 100 KB per 20000
points (glibc maps such blocks afresh, and their pages fault in: at 20000 points the kernel of
19fdcf6 took 181 ns per point with malloc's thresholds fixed and 210 without): mixed -3.4 % (AOT,
40 interleaved rounds, malloc's defaults, a busy machine; the committed bench_series runs before and
after it, 163 and 160 ns per point, do not resolve it). Gauss-Hermite's candidates collected in
_peaks_rest's scatter loop instead of a scan of their own: mixed -1.1 %. Tried and not kept (S10):
the exact peak walks across the points (every active point's next 8 terms per side in one buffer, one vexp per
round, the walk's tail test, compaction): the class of exact peak walks 226 -> 290 ns per point
(+28 %: the walk already costs ~2.5 ns per term, and each round's per-point bookkeeping cost more than
its blocks' latency); the walks' reference ln(t_mc/g) for every point in one vectorised loop
(_l_real_bf): mixed unchanged (Gauss-Hermite +11 %, which pays it unused; the strided peaks -4 %);
the peaks at mc <= 8 walked from m = 1 (right side only) and summed across the points with the m = 1
class's passes: that class -20 to -42 %, mixed +0.7 to +1.8 % (the extra collection pass over the
other points); _first_chunk not inlined: no change. Last, vexp's polynomial (vexp.py): a degree-9 fit
for (e^r - 1 - r)/r^2 in place of the degree-13 Taylor polynomial, the same measured accuracy and one
level of Estrin's scheme less: mixed 157 -> 151 ns per point (-4 %, every class -2 to -6 %; AOT, 60
interleaved rounds, malloc's thresholds fixed). Tried and not kept: a degree-7 q (relative error 8e-14)
for the terms' and nodes' exps at tolerances >= 1e-11, its error taken out of the tolerance: the exact
walks -5 %, mixed +0.6 % (AOT, 30 interleaved rounds).
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray, njit, types
from numba.extending import intrinsic

# absolute: bench_series.py loads this file as a stand-alone module
from analysis.models.vexp import slog, vexp, vlog

LN_2PI = math.log(2.0 * math.pi)
SQRT2 = math.sqrt(2.0)
# strided walks on the ln m! tables while the window stays below this m; Gauss-Hermite beyond, where
# its 6-8 nodes cost less than the ~17 strided terms (and the tables end at 2^15)
_STRIDE_MAX = 4096.0
# series_kernel visits the points of calls from this size on grouped by ln g, in this many groups
_GROUP_MIN = 256
_EIN1 = 1.317902151454404  # Ein(1) = sum_k 1/(k k!)
_C2 = 1.1464990725286428  # sum_k 1/(k^2 k!)
_LN2 = math.log(2.0)
_LN4 = math.log(4.0)
_CHUNK = 512  # points per pass of _first_class
_SCAN = 256  # points per block of _peaks_rest (their indices compacted, their inputs gathered)
_LN_GATE = math.log(16.0 / 2.58)  # lalias - this = ln(2.58/tol), see _one
# a lower bound of ln A0 (_stride's gate of rule (b)) at g >= 2: gauss ln(Ein(1) + ln 2) = 0.6987,
# exp ln(ln 2 Ein(1) + C2 + ln(2)^2/2) = 0.833
_LN_A0 = 0.69
_NGROUP = 256
_BLOCK = 16  # terms per block of the walks (_walk)
_M1_BLOCK = 8  # the first block of a walk from mc = 1 (_one, _first_chunk)

@intrinsic
def _data(typingctx, arr):  # noqa: ANN001, ANN202 (a numba intrinsic: typing and code generation)
    """The data pointer of a C-contiguous array (for carray views that carry no reference count).
    Any other layout is a typing error (review finding 6: a carray over the pointer of a strided
    array would read the wrong memory)."""
    if not isinstance(arr, types.Array) or arr.layout != "C":
        return None

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        return context.make_array(signature.args[0])(context, builder, args[0]).data

    return types.CPointer(arr.dtype)(arr), codegen


@njit(cache=True, error_model="numpy")
def _lnh(gauss: bool, m: float, lnm: float, p: float) -> float:
    if gauss:
        return -lnm - p / m
    return lnm - 1.5 * math.log(m * m + p)


@njit(cache=True, error_model="numpy")
def _psi1(m: float) -> tuple[float, float]:
    """Asymptotic models of digamma(m+1), trigamma(m+1) (window finding only)."""
    x = m + 1.0
    r = 1.0 / x
    r2 = r * r
    psi = math.log(x) - r * (0.5 + r * (1.0 / 12.0 - r2 / 120.0))
    tri = r * (1.0 + r * (0.5 + r * (1.0 / 6.0 - r2 / 30.0)))
    return psi, tri


@njit(cache=True, error_model="numpy")
def _dl(gauss: bool, m: float, lng: float, p: float) -> tuple[float, float]:
    """l'(m) and l''(m) of the Stirling model of the log summand."""
    psi, tri = _psi1(m)
    if gauss:
        r = 1.0 / m  # one division: they are the dearest arithmetic here
        pr = p * r
        d1 = r * (pr - 1.0)
        d2 = r * r * (1.0 - 2.0 * pr)
    else:
        s = m * m + p
        d1 = 1.0 / m - 3.0 * m / s
        d2 = -1.0 / (m * m) - 3.0 * (p - m * m) / (s * s)
    return lng - psi + d1, -tri + d2


@njit(cache=True, error_model="numpy")
def _d2(gauss: bool, m: float, p: float) -> float:
    """l''(m) of _dl alone (the same expressions, without the digamma and its log)."""
    r = 1.0 / (m + 1.0)
    r2 = r * r
    tri = r * (1.0 + r * (0.5 + r * (1.0 / 6.0 - r2 / 30.0)))
    if gauss:
        rm = 1.0 / m
        return -tri + rm * rm * (1.0 - 2.0 * p * rm)
    s = m * m + p
    return -tri - 1.0 / (m * m) - 3.0 * (p - m * m) / (s * s)


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _peaks(g: np.ndarray, q: np.ndarray, out: np.ndarray, n: int) -> None:
    """out[j] = _peak_m's Winitzki start (gauss) at every point j < n in one vectorised loop (SERIES7:
    its two logs by slog, vexp.py, instead of two libm calls per point in _one). x is clamped to
    [1e-4, 1e250], the range where _peak_m uses it (elsewhere _peak_m takes its own branches), so
    that the logs stay finite; at g = 0 the value is unused."""
    for j in range(n):
        p = 0.25 * q[j] * q[j]
        x = 2.0 * p / (g[j] * g[j])
        x = min(max(x, 1e-4), 1e250)
        l1 = slog(1.0 + x)
        wv = l1 * (1.0 - slog(1.0 + l1) / (2.0 + l1))
        out[j] = max(math.sqrt(2.0 * p / wv), 1.0)


@njit(cache=True, error_model="numpy")
def _widths(m0: np.ndarray, q: np.ndarray, out: np.ndarray, n: int) -> None:
    """out[j] = the width _one takes at the gauss peak start m0[j] (_peaks): min((-l'')^-1/2,
    4 sqrt(m0 + 1)), l'' = _d2, at every point j < n in one vectorised loop (PEAK8: its two
    divisions, one by a square root, and two square roots per point were a chain of ~20 ns in _one).
    The same expressions as _d2 and _one, in the same order and without contraction, so that the
    widths are _one's own to the bit; _one takes them where its peak is m0[j]."""
    for j in range(n):
        m = m0[j]
        p = 0.25 * q[j] * q[j]
        r = 1.0 / (m + 1.0)
        r2 = r * r
        tri = r * (1.0 + r * (0.5 + r * (1.0 / 6.0 - r2 / 30.0)))
        rm = 1.0 / m
        d2 = -tri + rm * rm * (1.0 - 2.0 * p * rm)
        w = 1.0 / math.sqrt(max(-d2, 1e-300))
        out[j] = min(w, 4.0 * math.sqrt(m + 1.0))


@njit(cache=True, error_model="numpy")
def _peaks_rest(g: np.ndarray, q: np.ndarray, lg: np.ndarray, done: np.ndarray, m0s: np.ndarray,
                w0s: np.ndarray, ghc: np.ndarray) -> int:
    """_peaks and _widths at the points not yet done (grouped calls, after _first_class: the class
    whose terms decrease from m = 1 needs neither), _SCAN points at a time: their indices compacted
    without a branch per point, g and q gathered, the two vectorised loops on the gathered values,
    the results scattered back into m0s and w0s (elsewhere they are not set). With the scatter, the
    candidates of _gh_class go into ghc, without a branch per point: terms not decreasing from m = 1
    and a peak start that can reach _GH_M0_MIN (a superset of _peak_m's: the start of _peaks, g >=
    1500, where x < 1e-4 gives m0 = g (1 + x/2), or x > 1e250, _peak_m's own branch). Returns their
    number."""
    npt = g.size
    ns = min(npt, _SCAN)
    cb = np.empty(ns, np.int64)
    buf = np.empty((4, ns))
    ng = 0
    gb = buf[0]
    qb = buf[1]
    mb = buf[2]
    wb = buf[3]
    for b0 in range(0, npt, _SCAN):
        nb = min(_SCAN, npt - b0)
        k = 0
        for t in range(nb):
            j = b0 + t
            cb[k] = j
            k += not done[j]
        for t in range(k):
            j = cb[t]
            gb[t] = g[j]
            qb[t] = q[j]
        _peaks(gb, qb, mb, k)
        _widths(mb, qb, wb, k)
        for t in range(k):
            j = cb[t]
            m0s[j] = mb[t]
            w0s[j] = wb[t]
            gj = gb[t]
            p = 0.25 * qb[t] * qb[t]
            big = (mb[t] >= _GH_M0_MIN) | (gj >= 1500.0) | (2.0 * p > 1e250 * (gj * gj))
            ghc[ng] = j
            ng += big & (lg[j] - _LN4 + 0.5 * p > 0.0)
    return ng


@njit(cache=True, error_model="numpy")
def _peak_m(gauss: bool, g: float, lng: float, p: float, m0w: float = 0.0) -> float:
    """The peak m0 >= 1 of the terms without their O(1/m) corrections. Gauss solves
    ln(m/g) = a/m^2 (a = p), m = g exp(W(x)/2) with x = 2a/g^2, uniformly good from the Poisson
    regime (m ~ g) to the a-dominated one (m ~ sqrt(a / ln(m/g))); W e^W = x gives
    e^(W/2) = sqrt(x/W), so m = sqrt(2a/W) without an exp. W from Winitzki's start (relative error
    < 2e-2, enough for a walk's start and for one Newton step before Gauss-Hermite); x < 1e-4:
    W = x - x^2; x > 1e250: W = ln x - ln ln x. exp: m = g. m0w >= 1: the Winitzki value of this
    point from _peaks (series_kernel's vectorised pre-pass), else (0) computed here."""
    if not gauss or p <= 0.0:
        return max(g, 1.0)
    x = 2.0 * p / (g * g)
    if x < 1e-4:
        return max(g * (1.0 + 0.5 * x), 1.0)
    if x > 1e250:
        lx = math.log(2.0 * p) - 2.0 * lng
        wv = lx - math.log(lx)
    elif m0w >= 1.0:
        return m0w
    else:
        # log, not log1p (here x >= 1e-4, l1 >~ 1e-4: the rounding of 1 + x costs ~1e-12 of relative
        # accuracy in a start value; libm's log1p was ~14 ns a call, 8 % of the peak class's time)
        l1 = math.log(1.0 + x)
        wv = l1 * (1.0 - math.log(1.0 + l1) / (2.0 + l1))
    return max(math.sqrt(2.0 * p / wv), 1.0)


@njit(cache=True, error_model="numpy")
def _newton_u(m: float, d1: float, d2: float) -> float:
    """One Newton step in u = ln m on the Stirling model of l'(m) = 0 (d1, d2: l', l'' at m),
    limited to a factor e^2; returns the new m >= 1."""
    du = m * d2
    step = -d1 / du if du < 0.0 else (0.5 if d1 > 0 else -0.5)
    return max(m * math.exp(min(max(step, -2.0), 2.0)), 1.0)


@njit(cache=True, error_model="numpy")
def _l_real(gauss: bool, m: float, g: float, lng: float, p: float, diff: float) -> float:
    """ln(t_m / g) at real m > 15 in Loader's form (bk_series.py, step 3):
    ln Poisson = -bd0(m, g) - ln(2 pi m)/2 - stirlerr(m), diff = m - g exactly.

    Near m = g (v = diff/(m+g), v^2 < 1e-2) ln(m/g) = 2 v (1 + v^2 P(v^2)) and the deviance
    bd0 = m ln(m/g) + g - m = diff v + 2 m v^3 P(v^2), P = sum_j v^(2j-2)/(2j+1), without a log and
    with absolute accuracy (Loader 2000). At the quadrature nodes m v^2 <= ~50, so the neglected part
    m v^(2J+3) stays below 1e-17 with J = 3, 5, 6, 9 terms for v^2 < 1e-6, 1e-4, 1e-3, 1e-2."""
    v = diff / (m + g)
    v2 = v * v
    if v2 >= 1e-2:
        lmg = math.log(m / g)  # not ln m - ln g: m times their rounding would show
        lnm = lng + lmg
        bd0 = m * lmg - diff
    else:
        if v2 < 1e-6:
            poly = 1.0 / 3 + v2 * (1.0 / 5 + v2 * (1.0 / 7))
        elif v2 < 1e-4:
            poly = 1.0 / 3 + v2 * (1.0 / 5 + v2 * (1.0 / 7 + v2 * (1.0 / 9 + v2 * (1.0 / 11))))
        elif v2 < 1e-3:
            poly = 1.0 / 3 + v2 * (1.0 / 5 + v2 * (1.0 / 7 + v2 * (1.0 / 9 + v2 * (
                1.0 / 11 + v2 * (1.0 / 13)))))
        else:
            poly = 1.0 / 3 + v2 * (1.0 / 5 + v2 * (1.0 / 7 + v2 * (1.0 / 9 + v2 * (1.0 / 11 + v2 * (
                1.0 / 13 + v2 * (1.0 / 15 + v2 * (1.0 / 17 + v2 * (1.0 / 19))))))))
        vp = v * v2 * poly
        lnm = lng + 2.0 * (v + vp)
        bd0 = diff * v + 2.0 * m * vp
    r = 1.0 / m
    r2 = r * r
    stirlerr = r * (1.0 / 12 + r2 * (-1.0 / 360 + r2 * (1.0 / 1260 + r2 * (-1.0 / 1680 + r2 * (1.0 / 1188)))))
    if gauss:
        lnh = -lnm - p * r
    else:
        lnh = lnm - 1.5 * math.log(m * m + p)
    return -bd0 - 0.5 * (LN_2PI + lnm) - stirlerr - lng + lnh


@njit(cache=True, error_model="numpy")
def _hexp(m: float, b: float) -> float:
    """h(m) = m / (m^2 + b)^(3/2) of the exponential correlation."""
    s = m * m + b
    return m / (s * math.sqrt(s))


@njit(cache=True, error_model="numpy")
def _split(x: float) -> float:
    """The high part of x with 26 significant bits (Veltkamp), so that d x_hi is exact for |d| < 2^27."""
    c = 134217729.0 * x
    return c - (c - x)


@njit(cache=True, error_model="numpy", inline="always")
def _fill(gauss: bool, m1: int, h: int, cnt: int, mc: int, lnghi: float, lnglo: float, pm: float,
          shift: float, fmc: float, p: float, hc: float, lhi: np.ndarray, llo: np.ndarray, invm: np.ndarray,
          jt: np.ndarray, xb: np.ndarray, eb: np.ndarray) -> None:
    """eb[j] = t_m / t_mc * e^-shift at m = m1 + h j, j < cnt, from the tables with exponents relative
    to mc so that they keep their absolute accuracy: lhi + llo = -ln m! - ln m (gauss) or -ln m!
    (exp) as a double-double, d ln g with ln g split in two (d ln g_hi exact), the gauss factor
    exp(p (1/mc - 1/m)) = exp(d pm / m), pm = p/mc, without the cancellation of 1/mc - 1/m; exp:
    times h(m)/h(mc) (hc = 1/h(mc)). d = m - mc comes as a float from jt[j] = j (no int to float
    conversion, which AVX2 cannot vectorise). Loops that LLVM vectorises (the kind is tested
    outside them: a branch inside keeps a loop scalar; the indices are affine in j, contiguous for
    h = 1) around one vexp call."""
    lc = lhi[mc]
    lcl = llo[mc]
    fd0 = float(m1 - mc)
    fh = float(h)
    if gauss:
        for j in range(cnt):
            # an unsigned index: no negative-index wraparound (a select that kept the loop scalar)
            m = np.uint64(m1 + h * j)
            d = fd0 + fh * jt[j]
            xb[j] = d * lnghi + (d * lnglo + ((lhi[m] - lc) + (llo[m] - lcl) - shift)) + d * pm * invm[m]
    else:
        for j in range(cnt):
            m = np.uint64(m1 + h * j)
            d = fd0 + fh * jt[j]
            xb[j] = d * lnghi + (d * lnglo + ((lhi[m] - lc) + (llo[m] - lcl) - shift))
    vexp(xb, eb, cnt)
    if not gauss:
        for j in range(cnt):
            fm = fmc + (fd0 + fh * jt[j])
            sq = fm * fm + p
            eb[j] *= fm / (sq * math.sqrt(sq)) * hc


@njit(cache=True, error_model="numpy", inline="always")
def _bsum(eb: np.ndarray, cnt: int) -> float:
    """eb[0] + ... + eb[cnt - 1] in four running sums (one chain of dependent additions, the
    latency of the sum of a block, was the walks' hottest instruction after the exps)."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    j = 0
    while j + 4 <= cnt:
        s0 += eb[j]
        s1 += eb[j + 1]
        s2 += eb[j + 2]
        s3 += eb[j + 3]
        j += 4
    while j < cnt:
        s0 += eb[j]
        j += 1
    return (s0 + s1) + (s2 + s3)


@njit(cache=True, error_model="numpy", inline="always")
def _walk(gauss: bool, g: float, lng: float, p: float, mc: int, h: int, tol: float, lhi: np.ndarray,
          llo: np.ndarray, invm: np.ndarray, cut_ok: bool, jt: np.ndarray, xb: np.ndarray,
          eb: np.ndarray, n0: int) -> tuple[float, float, int, float]:
    """Sum of the terms at m = mc + j h, times h, walking out from mc in blocks until the tails are
    bounded. h = 1 is the exact sum; h >= 2 the trapezoidal rule of the smooth summand on integer
    nodes: h times the sum over one residue class mod h differs from the full sum by the other
    terms of its discrete Fourier series, the characteristic function of the terms at 2 pi k/h,
    about exp(-w^2 (1 - cos 2 pi/h)) for a peak of width w (the caller picks h from w and the
    tolerance).

    Blocks (SERIES6): each side computes its next nb = xb.size terms at once (_fill: their exponents
    from the tables, one vectorised exp, vexp.py; a libm exp per term was a scalar call that kept
    every term loop scalar), sums them and tests once per block, on the block's two outermost
    terms. Both kinds are log-concave in m (gauss for m >= 2; exp for m >= 4: l'' <= -1/(m+1) + 2/m^2),
    so there the ratio R of the last two terms bounds every later one and the tail is below the
    geometric series e R/(1-R); a term above its predecessor is still left of the peak. A side stops
    once its tail bound is <= tol/2 (h = 1) or 3/8 tol (h >= 2, so that the tails and the aliasing,
    tol/4, _one, make <= tol; SERIES5, review finding 2) of the partial sum. The block may overshoot
    the term where a per-term test would have stopped by up to nb - 1 terms: they are summed (the
    bound only gets smaller) and counted. A block whose sum would pass 1e200 (the walk started far
    left of the peak) is recomputed relative to its largest term (rescale). Below m = 4 the exp walk
    goes on to m = 1 (left) or past it (right).

    n0: the members each side's first block takes (_first_block; at most nb). The left side of an
    exact walk (h = 1) whose rest down to m = 1 fits in the block it would take next, or in at most
    4 members more, sums that whole rest and ends: its tail is then empty (PEAK8: otherwise a side
    that stopped at m = 2 or 3 without passing the tail test took one more block for the last one
    or two terms).

    Returns ln(S/g) as (a, r) with ln(S/g) = a + ln r (the caller takes the log), the number of
    terms (-1 if a strided walk reached m < 1 before its tail was
    negligible: the caller then sums exactly; with ``cut_ok`` the left side then ends, complete: the
    terms below m = 1 are zero in the exact aliasing identity _one's proven bound uses) and the
    relative tail bound."""
    ntab = lhi.size
    nb = xb.size
    mc = min(max(mc, 1), ntab - 2)
    fmc = float(mc)
    hc = 1.0 if gauss else 1.0 / _hexp(fmc, p)
    pm = p * invm[mc]
    lnghi = _split(lng)
    lnglo = lng - lnghi
    mlc = 2 if gauss else 4  # log-concave from here on
    half = (0.5 if h == 1 else 0.375) * tol
    s = 1.0
    n = 1
    shift = 0.0
    tail_r = math.inf
    tail_l = 0.0
    for side in range(2):  # right, then left: one inlined copy of the block code
        eprev = 1.0 if side == 0 or shift == 0.0 else math.exp(-shift)
        m = mc  # the outermost m summed on this side
        while True:
            if side == 0:
                cnt = min(n0 if m == mc else nb, (ntab - 1 - m) // h)
                m1 = m + h  # the block is m1, m1 + h, ..., outermost last
            else:
                # blocks end at m >= mlc while there are members there, so that the stop test may
                # run; below mlc (exp: m = 1..3) the rest of the class is summed without a test
                lo = (m - mlc) // h
                lim = n0 if m == mc else nb
                cnt = min(lim, lo) if lo > 0 else (m - 1) // h
                if h == 1 and m - 1 <= min(lim + 4, nb):
                    cnt = m - 1  # the whole rest, m = 1 .. m - 1 (PEAK8)
                m1 = m - h * cnt  # the block is m1, ..., m - h: outermost first
            if cnt <= 0:
                if side == 1 and m > 1 and not cut_ok:  # a strided walk reached m < 1
                    return 0.0, 1.0, -1, math.inf
                break
            _fill(gauss, m1, h, cnt, mc, lnghi, lnglo, pm, shift, fmc, p, hc, lhi, llo, invm, jt, xb, eb)
            bs = _bsum(eb, cnt)
            if not (s + bs <= 1e200):  # far left of the peak: rescale to the block's largest term
                mx = xb[0]
                for j in range(1, cnt):
                    mx = max(mx, xb[j])
                shift += mx
                sc = math.exp(-mx)
                s *= sc
                eprev *= sc
                _fill(gauss, m1, h, cnt, mc, lnghi, lnglo, pm, shift, fmc, p, hc, lhi, llo, invm, jt, xb,
                      eb)
                bs = _bsum(eb, cnt)
            s += bs
            n += cnt
            if side == 0:
                m += h * cnt
                e = eb[cnt - 1]
                ep = eb[cnt - 2] if cnt >= 2 else eprev
            else:
                m = m1
                e = eb[0]
                ep = eb[1] if cnt >= 2 else eprev
                if m == 1 and h == 1:  # every term down to m = 1 is summed: no left tail
                    break
            eprev = e
            if side == 0:
                if e <= ep and m - h >= mlc and e * e <= half * s * (ep - e):  # e R/(1-R), R = e/ep
                    tail_r = e * e / (ep - e) if e > 0.0 else 0.0
                    break
            elif e <= ep and m > 1 and m >= mlc and e * e <= half * s * (ep - e):
                tail_l = e * e / (ep - e) if e > 0.0 else 0.0
                break
    # ln(t_mc / g): Loader's form (absolute accuracy) where m ln g and ln m! are large
    if mc > 15:
        lref = _l_real(gauss, fmc, g, lng, p, mc - g)
    else:
        lref = (mc - 1) * lng - g + lhi[mc] + llo[mc]
        lref += -p * invm[mc] if gauss else math.log(_hexp(fmc, p))
    # ln(S/g) = lbase + ln(sarg): the log is taken for the whole call at once (vlog, series_kernel)
    return lref + shift, s * h, n, (tail_r + tail_l) / s


@njit(cache=True, error_model="numpy")
def _alias_b(gauss: bool, g: float, lng: float, eg: float, c: float) -> float:
    """e^-g B(c) with eg = e^-g: B(c) >= e^g |T(theta)| for every theta with cos(theta) <= c
    (g >= 2), where T(theta) = sum_(m>=1) t_m e^(-i m theta) is the Fourier sum of the terms
    (bk_series.py, step 3):

        e^g |T| <= int_0^g psi(ln(g/u)) |exp(u e^(-i theta)) - 1| du/u,  psi = 1 (gauss), s -> s (exp).
    On u <= 1, |e^w - 1| <= e^|w| - 1: Ein(1) = sum 1/(k k!) (gauss); ln g Ein(1) + sum 1/(k^2 k!)
    (exp). On 1 <= u <= g, |e^w - 1| <= e^(u cos theta) + 1 <= e^(u c) + 1: ln g (exp: ln(g)^2/2)
    from the 1, and from e^(u c)/u the integral J(c) = int_1^g e^(u c) du/u (exp: times ln g >= psi).
    J(c) <= ln g for c <= 0 (e^(u c) <= 1). For c > 0 two bounds, the smaller is taken:
    e^(g c/2) ln(g/2) on [1, g/2] plus (2/g) e^(g c)/c on [g/2, g] (tight for g c >> 1), and
    e^(g c) ln g (e^(u c) <= e^(g c) on [1, g]; SERIES5, review finding 1: the first one's 2/(g c)
    is ~3e16/g at c = cos(pi/2) = 6e-17, which barred stride 4). With the second, B is continuous at
    c = 0. The proof needs no monotonicity of the expression B: J is increasing in c, and every
    theta with cos theta <= c is bounded through e^(u cos theta) <= e^(u c) directly."""
    if c <= 0.0:
        return eg * ((_EIN1 + 2.0 * lng) if gauss else (lng * _EIN1 + _C2 + 1.5 * lng * lng))
    egc = math.exp(-g * (1.0 - c))  # e^-g e^(g c)
    jc = min(math.exp(-g * (1.0 - 0.5 * c)) * (lng - _LN2) + 2.0 / (g * c) * egc, egc * lng)
    if gauss:
        return eg * (_EIN1 + lng) + jc
    return eg * (lng * _EIN1 + _C2 + 0.5 * lng * lng) + lng * jc


@njit(cache=True, error_model="numpy")
def _alias(gauss: bool, g: float, lng: float, h: int) -> float:
    """A bound on sum_(k=1)^(h-1) |T(2 pi k/h)|, the aliasing of the stride-h sum (_walk), in the
    units of S: T at 2 pi k/h and 2 pi (h-k)/h are conjugate, k = 1 and h-1 have cos(2 pi/h), every
    other k at most cos(4 pi/h), and _alias_b(c) bounds |T(theta)| wherever cos theta <= c."""
    eg = math.exp(-g)
    a = _alias_b(gauss, g, lng, eg, math.cos(2.0 * math.pi / h)) * (2.0 if h > 2 else 1.0)
    if h > 3:
        a += (h - 3) * _alias_b(gauss, g, lng, eg, math.cos(4.0 * math.pi / h))
    return a


@njit(cache=True, error_model="numpy")
def _c3(gauss: bool, m: float, p: float, w: float) -> float:
    """(sqrt(2) w)^3 l'''(m*)/6 from the Stirling model."""
    rx = 1.0 / (m + 1.0)
    rx2 = rx * rx
    psi2 = -rx2 * (1.0 + rx * (1.0 + 0.5 * rx))
    rm = 1.0 / m
    rm3 = rm * rm * rm
    if gauss:
        l3 = -psi2 - 2.0 * rm3 + 6.0 * p * rm3 * rm
    else:
        s = m * m + p
        l3 = -psi2 + 2.0 * rm3 - 6.0 * m * (m * m - 3.0 * p) / (s * s * s)
    sw = SQRT2 * w
    return sw * sw * sw * l3 / 6.0


@njit(cache=True, error_model="numpy", inline="always")
def _quadrature(gauss: bool, g: float, lng: float, p: float, mstar: float, w: float, gh: np.ndarray,
                k: int, n: int, xb: np.ndarray, eb: np.ndarray) -> tuple[float, float]:
    """ln(integral of t(m)/g dm): n-node Gauss-Hermite rule k centred at m*, scale sqrt(2) w.
    gh[2k] holds the nodes, gh[2k+1] ln(weight) + x^2. The nodes' exponents go into xb in blocks,
    exponentiated by one vexp call each (SERIES6). Returns (a, r) with the logarithm a + ln r."""
    sw = SQRT2 * w
    d0 = mstar - g
    lref = _l_real(gauss, mstar, g, lng, p, d0)
    s = 0.0
    nb = xb.size
    i0 = 0
    while i0 < n:
        c = min(nb, n - i0)
        for i in range(c):
            dm = d0 + sw * gh[2 * k, i0 + i]
            xb[i] = _l_real(gauss, g + dm, g, lng, p, dm) + gh[2 * k + 1, i0 + i] - lref
        vexp(xb, eb, c)
        s += _bsum(eb, c)
        i0 += c
    return lref, sw * s  # ln = lref + ln(sw s), by the call's vlog


@njit(cache=True, error_model="numpy", inline="always")
def _stride(gauss: bool, g: float, lng: float, p: float, mc: int, w: float, tol: float, lhi: np.ndarray,
            llo: np.ndarray, invm: np.ndarray, D: float, lalias: float) -> tuple[int, int, float]:
    """The stride of the walk of a peak at mc of width w (_one): (hw, hstride, a), hw the stride to
    walk, hstride rule (a)'s (hw == hstride: rule (a) or no stride; hw != hstride: rule (b), whose
    aliasing bound is a)."""
    ntab = lhi.size
    # stride h of the trapezoidal walk, two rules:
    # (a) measured: aliasing 4 exp(-w^2 (1 - cos(2 pi/h))) <= tol/4. That is exact for a Poisson
    #     peak of variance w^2 (its characteristic function); exp(-a/m) and the cut at m = 1 make
    #     it up to exp(-0.8 w^2 (...)) (measured, bench/bench_series.py), so w is taken 15 %
    #     smaller and m = 1 must lie 2 D + 10 below the peak in ln t.
    # (b) proven, where (a) allows no stride (the cut at m = 1 is near, or h < 4): the aliasing is at most
    #     _alias (bk_series.py, step 3), a bound that holds with the cut included. h from its
    #     leading term 4 e^(-g (1 - c))/(g c) against an estimate of S, walked only if _alias meets
    #     tol/8 of that estimate, and kept only if it meets tol/4 of the walk's own sum.
    we = 0.85 * w
    hstride = 1
    if we * we >= lalias:  # else 1 - lalias/we^2 < 0: the acos exceeds pi/2 and h <= 3, not taken (below)
        # ln(t_1 / t_mc): the strided sum needs the left tail to be negligible before m = 1
        x1 = (1 - mc) * lng + (lhi[1] - lhi[mc]) + (llo[1] - llo[mc])
        x1 += -p * (invm[1] - invm[mc]) if gauss else math.log(_hexp(1.0, p) / _hexp(float(mc), p))
        far1 = x1 < -(2.0 * D + 10.0)
        hstride = int(2.0 * math.pi / math.acos(1.0 - lalias / (we * we))) if far1 else 1
    # (a) only from h = 4 on: at h = 2 and 3 its margin fell short (SERIES4, dense random
    # samples against the tol-1e-16 sums: error 1.09 tol at tol 1e-10, g = 18.5, q = 14.9;
    # 1.99 tol at 1e-12, g = 21.7, q = 15.4; 1.07 tol at 1e-12 with h = 3, g = 28.3, q = 14.9).
    # Restricted: no error above 0.66 tol on 2 x 300000 random points per kind at tol 1e-4 .. 1e-12
    # (g 3-3000 and 12-60); those peaks go to (b) or the exact walk.
    if hstride <= 3:
        hstride = 1
    hw = hstride  # the stride walked, by rule (a), or (b) with cut_ok and its bound a
    a = math.inf
    if hstride < 2 and g >= 2.0 and g - lng >= lalias - _LN_GATE:
        # (b) keeps a stride only if _alias >= e^-g Ein(1) is <= tol/4 of the sum, and the sum is
        # <= 2/g (1 + tol) (h(m) <= 1/m, E[1/M; M >= 1] <= 2/g): so g - ln g >= ln(2 Ein(1)/tol)
        # - tol >= ln(2.58/tol) wherever it passes (the last step needs tol <= 0.021; _series
        # admits tol <= 1e-2), and this test skips no point that could pass. g >= 2 is _alias_b's
        # precondition (review finding 5: below g = 0.52 its gauss bound Ein(1) + 2 ln g is
        # negative; not reached before either, c1 > -1 below needing g >~ 2)
        mcc = min(max(mc, 1), ntab - 2)
        if mcc > 15:
            lest = _l_real(gauss, float(mcc), g, lng, p, mcc - g)
        else:
            lest = (mcc - 1) * lng - g + lhi[mcc] + llo[mcc]
            lest += -p * invm[mcc] if gauss else math.log(_hexp(float(mcc), p))
        lest += lng + math.log(2.5 * w)  # ln S ~ ln t_mc + ln(sqrt(2 pi) w)
        # PEAK8: _alias(h) >= e^-g A0 for every h >= 2 (A0 = Ein(1) + ln g, gauss; ln g Ein(1) + C2 +
        # ln(g)^2/2, exp: _alias_b's terms without J and at c > 0, the smaller), ln A0 >= _LN_A0 at
        # g >= 2, so a <= sest = tol/8 e^lest needs lest + g - _LN_A0 >= D: where it fails, no h
        # passes the test below and its acos, cos and exps are skipped (the same strides as before)
        if lest + g - _LN_A0 >= D:
            c1 = 1.0 - (D - lest - lng + math.log(8.0) + (0.0 if gauss else math.log(lng))) / g
            hp = int(2.0 * math.pi / math.acos(c1)) if c1 > -1.0 else 1
            a = _alias(gauss, g, lng, hp) if hp >= 2 else math.inf
            sest = 0.125 * tol * math.exp(lest)
            if a > sest and hp > 2:
                hp -= 1
                a = _alias(gauss, g, lng, hp)
            if a <= sest:
                hw = hp
    return hw, hstride, a


@njit(cache=True, error_model="numpy")
def _first_block(k: float, nb: int) -> int:
    """The size of a walk's first block on each side: the ~k = sqrt(2 D) w / h members a side needs
    for its tail to fall below the tolerance: floor(k) + 2 rounded up to whole vectors of 4, at most nb."""
    return min(nb, (int(k) + 5) & ~3) if k < nb else nb


@njit(cache=True, error_model="numpy", inline="always")
def _one(gauss: bool, g: float, lng: float, p: float, m0w: float, w0: float, tol: float, lhi: np.ndarray,
         llo: np.ndarray, invm: np.ndarray, gh: np.ndarray, rules: np.ndarray, D: float, zl: float,
         lalias: float, jt: np.ndarray, xb: np.ndarray, eb: np.ndarray) -> tuple[float, float, float, int]:
    """(a, r, relative bound, terms (nodes, negative, for Gauss-Hermite)) at one point g > 0, with
    ln(S/g) = a + ln r (series_kernel takes the logs r of the whole call in one vlog). m0w: the
    point's peak start from _peaks, w0 the width there (_widths; gauss). lhi, llo, invm: the table
    rows of the kind; D = ln(8/tol), zl = sqrt(2 D), lalias = ln(16/tol) (per call).

    Method choice: terms decreasing from m = 1 (or a peak below m = 9): exact walk. A wide peak
    whose window stays below m = 4096: strided walk on integer nodes (the measured rule; where the
    peak lies too close to m = 1 for it, the proven one, _alias), exact walk if the stride would be
    1. Beyond: Gauss-Hermite on the real summand, with the node count from the calibrated |c3|
    table (exact or strided walk if none fits)."""
    ntab = lhi.size
    m0 = 1.0
    w = 0.0
    mc = 1  # ln(t_2/t_1) <= 0 (gauss: log-concave, the terms decrease from m = 1 on): walk up from 1
    if not (gauss and lng - math.log(4.0) + 0.5 * p <= 0.0):
        m0 = _peak_m(gauss, g, lng, p, m0w)
        mc = int(m0 + 0.5)
    if mc > 8:
        if gauss and m0 == m0w:
            w = w0  # the vectorised pre-pass's (_widths), the same bits
        else:
            # l'' alone: the digamma's log is needed only by Gauss-Hermite's Newton step
            d2 = _d2(gauss, m0, p)
            w = 1.0 / math.sqrt(max(-d2, 1e-300))
            w = min(w, 4.0 * math.sqrt(m0 + 1.0))
        if m0 + 16.0 * w > _STRIDE_MAX:
            # wide peak at large m: Gauss-Hermite on the real summand. The rule tolerates a centre
            # off by a small fraction of w, so one Newton step from the start is enough
            # (bench/bench_series.py measures the achieved error).
            d1, d2 = _dl(gauss, m0, lng, p)
            mstar = _newton_u(m0, d1, d2)
            d2 = _d2(gauss, mstar, p)
            w = 1.0 / math.sqrt(max(-d2, 1e-300))
            c3 = abs(_c3(gauss, mstar, p, w))
            far = mstar + 16.0 * w > ntab - 8
            nr = rules.shape[0]
            j = nr - 1
            ok = False
            for jj in range(nr):
                if c3 <= rules[jj, 0]:
                    j = jj
                    ok = True
                    break
            lo_edge = mstar - max(zl, SQRT2 * rules[j, 3]) * w if ok else 0.0
            if (ok and lo_edge >= 16.0) or far:
                k = int(rules[j, 1]) if ok else gh.shape[0] // 2 - 1
                nn = int(rules[j, 2]) if ok else gh.shape[1]
                lv, sa = _quadrature(gauss, g, lng, p, mstar, w, gh, k, nn, xb, eb)
                # the integral's distance from the integer sum, 2 exp(-2 pi^2 w^2): 0 in doubles for w >= 7
                return lv, sa, tol + (2.0 * math.exp(-2.0 * math.pi**2 * w * w) if w < 7.0 else 0.0), -nn
            mc = int(mstar + 0.5)
        hw, hstride, a = _stride(gauss, g, lng, p, mc, w, tol, lhi, llo, invm, D, lalias)
        if hw >= 2:
            lv, sa, n, b = _walk(gauss, g, lng, p, mc, hw, tol, lhi, llo, invm, hw != hstride, jt, xb, eb,
                                 _first_block(zl * w / hw, xb.size))
            if hw == hstride:
                if n > 0:
                    # h <= 2 pi / acos(1 - lalias/we^2), so the aliasing 4 exp(-we^2 (1 - cos(2 pi/h)))
                    # is at most 4 exp(-lalias) = tol/4
                    return lv, sa, b + 0.25 * tol, n
            else:  # (b): the proof's check, on the walk's own sum; the bound reported is a's own
                sw = math.exp(lv + lng) * sa
                if sw > 0.0 and a <= 0.25 * tol * sw:
                    return lv, sa, b + a / sw, n
    # the exact walk (h = 1): a second inlined copy of _walk, with the stride a constant (one call
    # site for both: 4 % slower, module docstring)
    lv, sa, n, b = _walk(gauss, g, lng, p, mc, 1, tol, lhi, llo, invm, False, jt, xb, eb,
                         _first_block(zl * w, xb.size) if mc > 8 else
                         (min(_M1_BLOCK, xb.size) if mc == 1 else xb.size))
    return lv, sa, b, n


@njit(cache=True, error_model="numpy", inline="always")
def _first_chunk(g: np.ndarray, lg: np.ndarray, tol: float, over_g: bool, lhi: np.ndarray, llo: np.ndarray,
                 invm: np.ndarray, out: np.ndarray, nterms: np.ndarray, quad: np.ndarray, done: np.ndarray,
                 idx: np.ndarray, nf: int, work: np.ndarray) -> None:
    """_first_class on the points idx[:nf] (work[0, :nf] their p): the walk's first two blocks across
    the points, m = 2 .. 1 + _M1_BLOCK and then _BLOCK more, each followed by the walk's test; the
    points that fail the first are compacted to the front for the second. Each block is summed as
    _bsum sums it (four running sums over its members mod 4, then (s0 + s1) + (s2 + s3)) and added
    to the sum before it (1, the term m = 1, then the first block's), so that every result is
    _walk's to the last bit."""
    pp = work[0]
    hi = work[1]
    lo = work[2]
    e = work[3]
    ep = work[4]
    x = work[5]
    sv = work[10]
    for i in range(nf):
        lng = lg[idx[i]]
        h = _split(lng)
        hi[i] = h
        lo[i] = lng - h
        e[i] = 1.0
        sv[i] = 1.0
    half = 0.5 * tol
    m1 = 2
    cnt = _M1_BLOCK
    n = 1
    for _stage in range(2):
        for r in range(6, 10):
            for i in range(nf):
                work[r, i] = 0.0
        for m in range(m1, m1 + cnt):
            ps = work[6 + ((m - m1) & 3)]
            d = float(m - 1)
            c = lhi[m] + llo[m]
            im = invm[m]
            for i in range(nf):  # _fill's exponent at mc = 1: pm = p invm[1] = p, shift = 0
                x[i] = d * hi[i] + (d * lo[i] + c) + d * pp[i] * im
            for i in range(nf):
                ep[i] = e[i]
            vexp(x, e, nf)
            for i in range(nf):
                ps[i] += e[i]
        n += cnt
        k = 0
        for i in range(nf):
            ei = e[i]
            epi = ep[i]
            si = sv[i] + ((work[6, i] + work[7, i]) + (work[8, i] + work[9, i]))
            if ei <= epi and ei * ei <= half * si * (epi - ei):  # _walk's test, e R/(1-R) <= tol/2 of the sum
                j = idx[i]
                lv = -g[j] - pp[i]  # ln(t_1/g)
                out[0, j] = lv if over_g else lv + lg[j]
                out[1, j] = si
                out[2, j] = (ei * ei / (epi - ei) if ei > 0.0 else 0.0) / si
                nterms[j] = n
                quad[j] = False
                done[j] = True
            else:  # to the front, for the next block (k <= i)
                idx[k] = idx[i]
                pp[k] = pp[i]
                hi[k] = hi[i]
                lo[k] = lo[i]
                e[k] = ei
                sv[k] = si
                k += 1
        nf = k
        if nf == 0:
            return
        m1 += cnt
        cnt = _BLOCK


@njit(cache=True, error_model="numpy")
def _first_class(g: np.ndarray, q: np.ndarray, lg: np.ndarray, tol: float, over_g: bool, lhi: np.ndarray,
                 llo: np.ndarray, invm: np.ndarray, out: np.ndarray, nterms: np.ndarray, quad: np.ndarray,
                 done: np.ndarray) -> None:
    """The gauss points whose terms decrease from m = 1 (t_2 <= t_1, g > 0), across the points
    (SERIES7): the first two blocks of their exact walk (_walk from mc = 1: t_m/t_1 for m = 2 .. 9,
    then m = 10 .. 25 for the points whose tail test failed after the first; S10: 87 % of the class
    of the mixed sample passes after 8 terms at tol 1e-10, 98 % after 16), the same exponents from
    the same tables (lhi[1] = llo[1] = 0), in one vectorised loop and one vexp per m over up to
    _CHUNK points at a time, instead of one walk per point, then the walk's own tail test on each
    point's last two terms. A point that passes gets _walk's result (ln t_1/g = -g - p, the sum as
    out[1], 9 or 25 terms, the tail bound) and done[j] = True; the others are left to _one. The
    exponents, the exps, the sums and the test are _walk's (its first block from mc = 1 has
    _M1_BLOCK members, _one), operation for operation, so the results are _walk's bit for bit
    (tests/models: grouped calls, which take this path, equal small ones, which walk). The members
    are written always and counted where the class test holds (module docstring, S10: no faster
    than the branch by itself). Called for grouped calls only."""
    npt = g.size
    if lhi.size < _M1_BLOCK + _BLOCK + 2:
        return
    nall = 0
    for j in range(npt):  # the same test as below (and as _one's), so that idx holds every member
        p = 0.25 * q[j] * q[j]
        if g[j] > 0.0 and lg[j] - _LN4 + 0.5 * p <= 0.0:
            nall += 1
    if nall == 0:
        return
    # two allocations, sized to the class (a fit's calls of 18 points: eight buffers of _CHUNK each
    # made such a call 30 % slower)
    ch = min(_CHUNK, nall)
    idx = np.empty(ch, np.int64)
    work = np.empty((11, ch))
    nf = 0
    for j in range(npt):  # written always, kept where the test holds: no branch on the test
        p = 0.25 * q[j] * q[j]
        idx[nf] = j
        work[0, nf] = p
        nf += (g[j] > 0.0) & (lg[j] - _LN4 + 0.5 * p <= 0.0)
        if nf == ch:
            _first_chunk(g, lg, tol, over_g, lhi, llo, invm, out, nterms, quad, done, idx, nf, work)
            nf = 0
    if nf > 0:
        _first_chunk(g, lg, tol, over_g, lhi, llo, invm, out, nterms, quad, done, idx, nf, work)


# ------------------------------------------------------------------ Gauss-Hermite across the points
# GH8: the Gauss-Hermite class of grouped gauss calls, evaluated across the points (as _first_class does
# for the m = 1 class): _gh_class finds the points that _one would send to the quadrature, _gh_chunk
# computes their Newton step, width, c3 and rule in vector loops and their nodes with the node index
# outer and the points of one rule inner, on _l_real's two forms made branch-free (_l_real_bf).
_GH_M0_MIN = 1564.0  # m0 + 16 w <= m0 + 64 sqrt(m0 + 1) <= _STRIDE_MAX below this: never Gauss-Hermite
_GH_ROWS = 13  # work rows of _gh_chunk


@njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
def _l_real_bf(gauss: bool, m: float, g: float, lng: float, p: float, diff: float) -> float:
    """_l_real without branches, so that a loop over points around it vectorises: both of Loader's
    forms are computed and the one _l_real takes is selected (v^2 >= 1e-2: ln(m/g) by slog; else the
    series in v with _l_real's longest polynomial, J = 9 terms, which meets its 1e-17 bound for every
    v^2 < 1e-2, so the shorter ones _l_real takes at smaller v^2 are not needed). Same domain (m > 15)."""
    v = diff / (m + g)
    v2 = v * v
    poly = 1.0 / 3 + v2 * (1.0 / 5 + v2 * (1.0 / 7 + v2 * (1.0 / 9 + v2 * (1.0 / 11 + v2 * (
        1.0 / 13 + v2 * (1.0 / 15 + v2 * (1.0 / 17 + v2 * (1.0 / 19))))))))
    vp = v * v2 * poly
    lml = slog(m / g)  # not ln m - ln g: m times their rounding would show
    use_log = v2 >= 1e-2
    lmg = lml if use_log else 2.0 * (v + vp)
    bd0 = m * lml - diff if use_log else diff * v + 2.0 * m * vp
    lnm = lng + lmg
    r = 1.0 / m
    r2 = r * r
    stirlerr = r * (1.0 / 12 + r2 * (-1.0 / 360 + r2 * (1.0 / 1260 + r2 * (-1.0 / 1680 + r2 * (1.0 / 1188)))))
    if gauss:
        lnh = -lnm - p * r
    else:
        lnh = lnm - 1.5 * slog(m * m + p)
    return -bd0 - 0.5 * (LN_2PI + lnm) - stirlerr - lng + lnh


# _one's _peak_m, _d2 and _c3, inlined where the loops over points call them (a call to a compiled
# function that is not inlined keeps a loop scalar and costs a call per point)
_peak_m_in = njit(cache=True, error_model="numpy", inline="always")(_peak_m.py_func)
_d2_in = njit(cache=True, error_model="numpy", inline="always")(_d2.py_func)
_c3_in = njit(cache=True, error_model="numpy", inline="always")(_c3.py_func)


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _gh_chunk(tol: float, zl: float, over_g: bool, rules: np.ndarray, gh: np.ndarray, out: np.ndarray,
              nterms: np.ndarray, quad: np.ndarray, done: np.ndarray, idx: np.ndarray, nc: int,
              work: np.ndarray, rix: np.ndarray, perm: np.ndarray) -> None:
    """_one's Gauss-Hermite path (gauss) on the points idx[:nc] whose peak start m0 >= _GH_M0_MIN (work
    rows 0-3: their g, ln g, p, m0), across the points: _one's tests (m0 + 16 w > _STRIDE_MAX; the
    Newton step, _dl with slog for the digamma's log and the step's exp by vexp; the width and |c3|,
    _d2 and _c3; the rule and the lo_edge test; a point that fails one is left to _one, done[j] stays
    False), then the accepted points sorted by rule and each rule's l(m*) and nodes with the node index
    outer, the points inner (_l_real_bf, one vexp per node over the points), and the bound's exp in one
    vexp. Results as _one's within the rounding of the logs and exps (tests/models: against _one in
    small calls and against a high-precision reference). The kind is the constant True in every loop
    (a branch on it inside a loop keeps the loop scalar); the exponential correlation's quadrature
    points stay with _one (a second copy of this code for them doubled the compile time of the
    kernel's addition)."""
    gv = work[0]
    lgv = work[1]
    pv = work[2]
    mv = work[3]
    x = work[4]
    e = work[5]
    d1v = work[6]
    d2v = work[7]
    wv = work[8]
    d0v = work[9]
    lrv = work[10]
    sv = work[11]
    cand = work[12]
    nr = rules.shape[0]
    for t in range(nc):  # _one's test: the peak's window reaches past _STRIDE_MAX (mc > 8: m0 >= 1564)
        m0 = mv[t]
        w = 1.0 / math.sqrt(max(-_d2_in(True, m0, pv[t]), 1e-300))
        w = min(w, 4.0 * math.sqrt(m0 + 1.0))
        cand[t] = 1.0 if m0 + 16.0 * w > _STRIDE_MAX else 0.0
        x[t] = m0 + 1.0  # the digamma's log of _dl at m0
    vlog(x, e, nc)
    for t in range(nc):  # _dl (Stirling model of l', l'') at m0, then _newton_u's step
        m = mv[t]
        r = 1.0 / (m + 1.0)
        r2 = r * r
        psi = e[t] - r * (0.5 + r * (1.0 / 12.0 - r2 / 120.0))
        tri = r * (1.0 + r * (0.5 + r * (1.0 / 6.0 - r2 / 30.0)))
        rm = 1.0 / m
        pr = pv[t] * rm
        d1 = lgv[t] - psi + rm * (pr - 1.0)
        du = m * (-tri + rm * rm * (1.0 - 2.0 * pr))
        step = -d1 / du if du < 0.0 else (0.5 if d1 > 0 else -0.5)
        x[t] = min(max(step, -2.0), 2.0)
    vexp(x, e, nc)
    for t in range(nc):  # m*, its width and |c3| (into e)
        ms = max(mv[t] * e[t], 1.0)
        mv[t] = ms
        p = pv[t]
        w = 1.0 / math.sqrt(max(-_d2_in(True, ms, p), 1e-300))
        wv[t] = w
        e[t] = abs(_c3_in(True, ms, p, w))
    for t in range(nc):
        rix[t] = nr
    for jj in range(nr - 1, -1, -1):  # the first rule whose |c3| limit holds (limits ascending)
        lim = rules[jj, 0]
        for t in range(nc):
            rix[t] = jj if e[t] <= lim else rix[t]
    for t in range(nc):  # _one's lo_edge test (a rule found, every node at m >= 16)
        ok = rix[t] < nr
        rj = rix[t] if ok else nr - 1
        lo_edge = mv[t] - max(zl, SQRT2 * rules[rj, 3]) * wv[t]
        rix[t] = rj if (ok and lo_edge >= 16.0 and cand[t] > 0.0) else -1
    # the accepted points sorted by rule (a counting sort into perm)
    counts = np.zeros(nr + 1, np.int64)
    for t in range(nc):
        counts[rix[t] + 1] += 1  # rejected points (-1) in counts[0]
    nacc = nc - counts[0]
    if nacc == 0:
        return
    counts[0] = 0
    for k in range(nr):
        counts[k + 1] += counts[k]
    for t in range(nc):
        k = rix[t]
        if k >= 0:
            perm[counts[k]] = t
            counts[k] += 1  # now the end of rule k's segment
    # gathered in the sorted order: g, ln g, p, sqrt(2) w, m* - g into rows 6, 7, 4, 11, 9
    for u in range(nacc):
        t = perm[u]
        d1v[u] = gv[t]
        d2v[u] = lgv[t]
        x[u] = pv[t]
        sv[u] = SQRT2 * wv[t]
        d0v[u] = mv[t] - gv[t]
    acc = work[3]  # m* no longer needed (m* - g is in d0v): the sums
    xb = work[2]  # p is in x now: the exponents
    ebuf = work[0]  # g is in d1v: the exps
    u0 = 0
    for k in range(nr):
        u1 = counts[k]
        cnt = u1 - u0
        if cnt > 0:
            kr = int(rules[k, 1])
            nn = int(rules[k, 2])
            # i = -1: l(m*) itself (node 0 at m*), the reference of the nodes' exponents and the result's
            # log; one inlined copy of _l_real_bf for both (each copy costs compile time)
            for i in range(-1, nn):
                xi = gh[2 * kr, i] if i >= 0 else 0.0
                for u in range(cnt):
                    v = np.uint64(u0 + u)  # unsigned: no negative-index wraparound select (_fill)
                    gu = d1v[v]
                    dm = d0v[v] + sv[v] * xi
                    xb[u] = _l_real_bf(True, gu + dm, gu, d2v[v], x[v], dm)
                if i < 0:
                    for u in range(cnt):
                        v = np.uint64(u0 + u)
                        lrv[v] = xb[u]
                        acc[v] = 0.0
                    continue
                lw = gh[2 * kr + 1, i]
                for u in range(cnt):
                    xb[u] += lw - lrv[np.uint64(u0 + u)]
                vexp(xb, ebuf, cnt)
                for u in range(cnt):
                    acc[np.uint64(u0 + u)] += ebuf[u]
            for u in range(u0, u1):
                nterms[idx[perm[u]]] = nn
        u0 = u1
    # the integral's distance from the integer sum, 2 exp(-2 pi^2 w^2) (0 in doubles for w >= 7: vexp's
    # argument is then below -745)
    for u in range(nacc):
        xb[u] = -math.pi**2 * sv[u] * sv[u]
    vexp(xb, ebuf, nacc)
    for u in range(nacc):
        j = idx[perm[u]]
        out[0, j] = lrv[u] if over_g else lrv[u] + d2v[u]
        out[1, j] = sv[u] * acc[u]  # its log is taken with the call's (series_kernel)
        out[2, j] = tol + 2.0 * ebuf[u]
        quad[j] = True
        done[j] = True


@njit(cache=True, error_model="numpy")
def _gh_class(ghc: np.ndarray, ng: int, g: np.ndarray, q: np.ndarray, lg: np.ndarray, m0s: np.ndarray,
              tol: float, zl: float, over_g: bool, rules: np.ndarray, gh: np.ndarray, out: np.ndarray,
              nterms: np.ndarray, quad: np.ndarray, done: np.ndarray) -> None:
    """The gauss points of a grouped call that _one would evaluate by Gauss-Hermite, across the points
    (GH8): of the candidates ghc[:ng] (a superset, collected by _peaks_rest), a scalar pass takes the
    ones whose _peak_m is >= _GH_M0_MIN, up to _CHUNK at a time, and _gh_chunk evaluates those that
    pass the rest of _one's tests; the others stay for _one. The chunk buffers are allocated at the
    first such point (a call without one allocates nothing)."""
    idx = np.empty(0, np.int64)
    rix = idx
    perm = idx
    work = np.empty((0, 0))
    ch = 0
    nc = 0
    for t in range(ng):
        j = ghc[t]
        if not g[j] > 0.0:
            continue
        p = 0.25 * q[j] * q[j]
        lng = lg[j]
        m0 = _peak_m_in(True, g[j], lng, p, m0s[j])
        if m0 < _GH_M0_MIN:
            continue
        if ch == 0:
            ch = min(_CHUNK, ng - t)
            idx = np.empty(ch, np.int64)
            rix = np.empty(ch, np.int64)
            perm = np.empty(ch, np.int64)
            work = np.empty((_GH_ROWS, ch))
        idx[nc] = j
        work[0, nc] = g[j]
        work[1, nc] = lng
        work[2, nc] = p
        work[3, nc] = m0
        nc += 1
        if nc == ch:
            _gh_chunk(tol, zl, over_g, rules, gh, out, nterms, quad, done, idx, nc, work, rix, perm)
            nc = 0
    if nc > 0:
        _gh_chunk(tol, zl, over_g, rules, gh, out, nterms, quad, done, idx, nc, work, rix, perm)

@njit(cache=True, error_model="numpy", inline="always")
def _gcode(lng: float, dn: bool) -> int:
    """The group of a point in series_kernel's visiting order: floor(4 (ln g + 32)) clipped to
    0 .. _NGROUP - 1 (quarters of ln g from g = e^-32 to e^32; 64 groups of whole units were ~1 %
    slower), without a branch; _NGROUP (a last group, not visited) for a point already done."""
    k = int(min(max(4.0 * (lng + 32.0), 0.0), _NGROUP - 0.5))
    return _NGROUP if dn else k


@njit(cache=True, error_model="numpy", nogil=True)  # dask threads of the maps run it in parallel
def series_kernel(gauss: bool, g: np.ndarray, q: np.ndarray, tol: float, over_g: bool, tabs: np.ndarray,
                  gh: np.ndarray, rules: np.ndarray, out: np.ndarray, nterms: np.ndarray,
                  quad: np.ndarray) -> int:
    """The series (over g if ``over_g``) at every point: out[0] its logarithm (-inf where it is 0),
    out[1] its value, out[2] the relative bound; nterms terms or nodes, quad True for
    Gauss-Hermite. Returns 0, or 1 (g) / 2 (q) at the first value that is not finite and >= 0.

    tabs: rows -ln m! - ln m (hi, lo), -ln m! (hi, lo), 1/m. gh: Gauss-Hermite rules (see _quadrature).
    rules[j] = (|c3| limit, rule index, nodes, largest node) for the tolerance level, |c3| ascending."""
    # views of the tables without a reference count (carray of the data pointers; the caller's arrays
    # keep the memory alive): numba increments and decrements the count of every array argument of
    # each inlined call, an atomic operation, five per point and three per walk otherwise
    ntab = tabs.shape[1]
    lhi = carray(_data(tabs[0] if gauss else tabs[2]), ntab)
    llo = carray(_data(tabs[1] if gauss else tabs[3]), ntab)
    invm = carray(_data(tabs[4]), ntab)
    gh = carray(_data(gh), gh.shape)
    rules = carray(_data(rules), rules.shape)
    # the walks' block buffers (_walk): nb terms at a time. nb reaches the loops as a run-time value (a
    # constant trip count of 8 is unrolled by LLVM and then stays scalar: numba leaves SLP off)
    nb = _BLOCK if ntab > _BLOCK else 1
    jbuf = np.arange(0.0, nb)
    xbuf = np.empty(nb)
    ebuf = np.empty(nb)
    jt = carray(_data(jbuf), nb)
    xb = carray(_data(xbuf), nb)
    eb = carray(_data(ebuf), nb)
    D = math.log(1.0 / tol) + math.log(8.0)
    zl = math.sqrt(2.0 * D)
    lalias = math.log(16.0 / tol)
    npt = g.size
    # Large calls evaluate the points grouped by floor(4 ln g) (a stable counting sort of their
    # indices), so that neighbours take the same method
    # and walks of similar length: the branches predict (on the mixed sample in random order a few
    # % of the time, bench/results/series.md). Small calls (a fit's 18 angles, already ordered) skip it.
    grouped = npt >= _GROUP_MIN
    for i in range(npt):  # every value is checked before any is evaluated
        if not (g[i] >= 0.0 and g[i] < math.inf):
            return 1
        if not (q[i] >= 0.0 and q[i] < math.inf):
            return 2
    # ln g of every point in one vectorised loop (vlog; -inf at g = 0), not a libm call per point
    # (S10: in out[0], which each point's result overwrites only after its last read of ln g, so that
    # the call faults in fewer fresh pages; the peaks' starts and widths live in out[1] and out[2]
    # likewise, until the point's value and bound replace them. Measured -3.4 % on a busy machine,
    # within the noise of bench_series' own runs: the module docstring)
    lg = out[0]
    vlog(g, lg, npt)
    # ln(S/g) of each point = out[0] + ln(out[1]): the walks' and the quadrature's final logs, for the
    # whole call in one vlog after the loop (out[1] holds the arguments until then)
    sarg = out[1]
    m0s = out[1]  # the gauss peaks' start values, vectorised (_peaks)
    w0s = out[2]  # and their widths (_widths)
    done = np.zeros(npt if grouped else 0, np.bool_)
    order = np.empty(npt if grouped else 0, np.int32)
    if gauss:
        if grouped:  # small calls (a fit's 18 angles): the walks, which give the same bits
            _first_class(g, q, lg, tol, over_g, lhi, llo, invm, out, nterms, quad, done)
            # order holds the candidates of _gh_class until the sort
            ng = _peaks_rest(g, q, lg, done, m0s, w0s, order)
        else:
            _peaks(g, q, m0s, npt)
            _widths(m0s, q, w0s, npt)
        if grouped:  # Gauss-Hermite across the points (GH8); small calls take _one's quadrature
            _gh_class(order, ng, g, q, lg, m0s, tol, zl, over_g, rules, gh, out, nterms, quad, done)
    # the visiting order (grouped calls): indices only; the points are read through it and the results
    # written in place (SERIES7: no copies of the inputs and outputs). The points the class passes have
    # done go to a last group, _NGROUP, which is not visited (no branch per point on done)
    nvis = npt
    if grouped:
        counts = np.zeros(_NGROUP + 2, np.int64)
        for i in range(npt):
            counts[_gcode(lg[i], done[i]) + 1] += 1
        for j in range(_NGROUP + 1):
            counts[j + 1] += counts[j]
        nvis = counts[_NGROUP]
        for i in range(npt):
            k = _gcode(lg[i], done[i])
            order[counts[k]] = i
            counts[k] += 1
    for jj in range(nvis):
        j = order[jj] if grouped else jj
        gi = g[j]
        qi = q[j]
        p = 0.25 * qi * qi if gauss else qi * qi
        if gi == 0.0:  # only m = 1 survives: S/g = h(1), S = 0
            lv = _lnh(gauss, 1.0, 0.0, p) if over_g else -math.inf
            sa = 1.0
            b = 0.0
            n = 1
        else:
            lng = lg[j]
            lv, sa, b, n = _one(gauss, gi, lng, p, m0s[j], w0s[j] if gauss else 0.0, tol, lhi, llo, invm, gh,
                                rules, D, zl, lalias, jt, xb, eb)
            if not over_g:
                lv += lng
        out[0, j] = lv
        sarg[j] = sa
        out[2, j] = b
        nterms[j] = n if n > 0 else -n
        quad[j] = n < 0
    # the block buffers are referenced until here: jt, xb and eb are views of their memory without a
    # reference count, and numba frees an array after its last use. Without this, a call of 16 points
    # (SERIES7) had its ln g buffer, allocated after them, in xbuf's freed memory (fixed-size pool)
    ebuf[0] = xbuf[0] + jbuf[0]
    vlog(sarg, sarg, npt)  # ln(sarg), in place
    for j in range(npt):
        out[0, j] += sarg[j]
    vexp(out[0], out[1], npt)  # the values, all at once (-inf -> 0; lv <= 0 here: S <= 1, S/g <= 1)
    return 0
