"""``exp`` and ``log`` for compiled loops, in a form the compiler vectorises.

Numba turns ``math.exp`` and ``math.log`` into calls of the C library, one
sample at a time; without Intel's SVML nothing vectorises a loop holding them,
and in the li2007 kernel they cost more than the rest of the arithmetic. The
versions here are branch-free polynomials on the IEEE 754 fields of the
argument, so a loop over samples becomes SIMD code. Both are within 1 unit in
the last place of the C library on normal arguments (tested). Callers compile
with ``error_model="numpy"``: Python's check for a zero divisor would put a
branch in the loop.

- :func:`exp` for finite ``x ≤ 709`` (NaN gives 0 and +inf NaN; the kernels pass
  neither): ``x = k·ln 2 + r`` with ``|r| ≤ ln 2 / 2`` (ln 2 in two parts, so ``k·ln 2``
  is exact), ``exp r`` by its Taylor series to ``r¹³`` (truncation below 1e-17), times
  ``2^k`` built from its bits. Arguments below −708 give 0 instead of a subnormal
  number.
- :func:`pairwise_sum`: ``a.sum()`` of a float64 array in NumPy's own
  (pairwise) order, to the last bit, for kernels whose decisions must be the
  NumPy reference's where a value sits exactly on a sum; :func:`pairwise_sum_span`
  the same of an array that is 0 outside a span, reading the span alone.
- :func:`log` for positive normal ``x``: ``x = 2^e·m`` with ``m`` in
  ``[√½, √2)``; with ``f = m − 1`` and ``s = f / (2 + f)``,
  ``log m = 2 atanh s = f − s·(f − R)``, ``R = Σₖ 2s²ᵏ/(2k + 1)`` to k = 10
  (``s² ≤ 0.0295``, truncation below 1e-17).
"""

from __future__ import annotations

import math
from decimal import Decimal

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

_MANTISSA = np.int64(0x000FFFFFFFFFFFFF)
_ONE_BITS = np.int64(0x3FF0000000000000)
_SQRT2 = math.sqrt(2.0)
_LOG2E = 1.0 / math.log(2.0)
# ln 2 = _LN2_HI + _LN2_LO, _LN2_HI with 32 trailing zero bits so that k·_LN2_HI is exact for |k| < 2²⁰
_LN2_HI = float(np.array([np.array([math.log(2.0)]).view(np.int64)[0] & ~0xFFFFFFFF]).view(np.float64)[0])
_LN2_LO = float(Decimal("0.69314718055994530941723212145817656807550") - Decimal(_LN2_HI))
_EXP_TERMS = tuple(1.0 / math.factorial(k) for k in range(14))
_LOG_TERMS = tuple(2.0 / (2 * k + 1) for k in range(1, 11))


@intrinsic
def _bits(typingctx, x):
    """The IEEE 754 bits of a float64, as int64."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _float(typingctx, b):
    """The float64 whose IEEE 754 bits are the int64 ``b``."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def borrowed(typingctx, array):
    """``array`` without its reference count, for the hot loops of a kernel that owns it.

    Numba counts the references to an array: every compiled function increments
    the count of each array it is given, and decrements it on return; a view
    (``a[row]``) does too. The count is an atomic operation on memory, and the
    threads of a parallel loop share the arrays they read, so on li2007's
    curves it cost a tenth of the time. The array returned views the same
    memory but has no owner record (a null ``meminfo``), and Numba skips the
    count of such arrays. It must not outlive ``array``, nor be returned to
    Python."""

    def codegen(context, builder, signature, args):
        view = context.make_array(signature.args[0])(context, builder, value=args[0])
        view.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
        view.parent = context.get_constant_null(types.pyobject)
        return view._getvalue()

    return array(array), codegen


@njit(cache=True, inline="always")
def exp(x):
    k = np.floor(x * _LOG2E + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    c = _EXP_TERMS
    p = c[13]
    p = p * r + c[12]
    p = p * r + c[11]
    p = p * r + c[10]
    p = p * r + c[9]
    p = p * r + c[8]
    p = p * r + c[7]
    p = p * r + c[6]
    p = p * r + c[5]
    p = p * r + c[4]
    p = p * r + c[3]
    p = p * r + c[2]
    p = p * r + c[1]
    p = p * r + c[0]
    k = max(k, -1021.0)
    scale = _float((np.int64(k) + np.int64(1023)) << np.int64(52))
    return p * scale if x >= -708.0 else 0.0


@njit(cache=True, inline="always")
def log(x):
    b = _bits(x)
    e = ((b >> 52) & 0x7FF) - 1023
    m = _float((b & _MANTISSA) | _ONE_BITS)
    big = m > _SQRT2
    m = 0.5 * m if big else m
    k = float(e) + (1.0 if big else 0.0)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    c = _LOG_TERMS
    r = c[9]
    r = r * z + c[8]
    r = r * z + c[7]
    r = r * z + c[6]
    r = r * z + c[5]
    r = r * z + c[4]
    r = r * z + c[3]
    r = r * z + c[2]
    r = r * z + c[1]
    r = r * z + c[0]
    r = r * z
    return k * _LN2_HI + ((f - s * (f - r)) + k * _LN2_LO)


@njit(cache=True, inline="always")
def is_normal(x):
    """Whether ``x`` is a positive normal float64, the domain of :func:`log`."""
    return x >= 2.2250738585072014e-308 and x <= 1.7976931348623157e308


@njit(cache=True, inline="always")
def order_key(x):
    """An int64 that orders like the float ``x`` (``−0 < +0``; NaN excluded), so that a
    maximum over floats becomes an integer maximum, which vectorises."""
    b = _bits(x)
    return b ^ ((b >> 63) & 0x7FFFFFFFFFFFFFFF)


@njit(cache=True, inline="always")
def from_order_key(k):
    """The float of :func:`order_key` ``k``."""
    return _float(k ^ ((k >> 63) & 0x7FFFFFFFFFFFFFFF))


@njit(cache=True, error_model="numpy")
def _block_sum(a, start, n):
    """NumPy's pairwise sum of ``n ≤ 128`` terms: 8 partial sums, then the rest in order."""
    start = np.uint64(start)
    if n < 8:
        total = 0.0
        for i in range(n):
            total += a[start + np.uint64(i)]
        return total
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - n % 8:
        k = start + np.uint64(i)
        r0, r1, r2, r3 = r0 + a[k], r1 + a[k + 1], r2 + a[k + 2], r3 + a[k + 3]
        r4, r5, r6, r7 = r4 + a[k + 4], r5 + a[k + 5], r6 + a[k + 6], r7 + a[k + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for k in range(i, n):
        total += a[start + np.uint64(k)]
    return total


@njit(cache=True, error_model="numpy")
def _block_sum_span(a, start, n, lo, hi):
    """:func:`_block_sum` of ``a[start:start + n]`` where ``a`` is 0 outside ``lo ≤ i < hi``
    (``lo`` a multiple of 8, ``start`` too), reading only that span. Each of the 8 partial
    sums adds its terms in the same order, and adding 0 changes no sum, so the result is
    the same to the bit."""
    if lo <= start and hi >= start + n:
        return _block_sum(a, start, n)
    lo, hi = max(lo, start), min(hi, start + n)
    if lo >= hi:
        return 0.0
    if n < 8:
        total = 0.0
        for i in range(lo, hi):
            total += a[np.uint64(i)]
        return total
    main = start + n - n % 8
    r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = 0.0
    for i in range(lo, min(hi, main), 8):  # hi is a multiple of 8 or the array's end
        k = np.uint64(i)
        r0, r1, r2, r3 = r0 + a[k], r1 + a[k + 1], r2 + a[k + 2], r3 + a[k + 3]
        r4, r5, r6, r7 = r4 + a[k + 4], r5 + a[k + 5], r6 + a[k + 6], r7 + a[k + 7]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(max(main, lo), hi):
        total += a[np.uint64(i)]
    return total


@njit(cache=True, inline="always")
def span8(lo, hi, n):
    """The span ``lo ≤ i < hi`` of an array of ``n`` widened to multiples of 8 (or ``n``):
    the samples :func:`pairwise_sum_span` reads."""
    return lo - lo % 8, min(n, hi + (-hi) % 8)


@njit(cache=True, error_model="numpy")
def pairwise_sum(a):
    """``a.sum()`` in NumPy's pairwise order, to the last bit.

    The mean threshold compares samples with the mean of the lit ones; a curve
    whose lit samples are all equal sits exactly on it, so its fate depends on
    how the sum was rounded. Summing as NumPy does keeps such curves with the
    reference. Above 128 terms NumPy sums the two halves (the first a multiple
    of 8) and adds them."""
    return pairwise_sum_span(a, 0, a.size)


@njit(cache=True, error_model="numpy")
def pairwise_sum_span(a, lo, hi):
    """:func:`pairwise_sum` of an array that is 0 outside ``lo ≤ i < hi``, a span widened
    by :func:`span8`, reading only that span (the fits of a lobe: a hundred samples of 241)."""
    n = a.size
    if n <= 128:
        return _block_sum_span(a, 0, n, lo, hi)
    half = n // 2
    half -= half % 8
    if n - half <= 128:  # up to about 256 samples: one halving
        return _block_sum_span(a, 0, half, lo, hi) + _block_sum_span(a, half, n - half, lo, hi)
    return _pairwise_sum_deep(a, lo, hi)


@njit(cache=True, error_model="numpy")
def _pairwise_sum_deep(a, lo, hi):
    """:func:`pairwise_sum_span` of any length, the halving on an explicit stack."""
    starts = np.empty(64, np.int64)
    sizes = np.empty(64, np.int64)
    stages = np.empty(64, np.int64)
    partial = np.empty(64)
    starts[0], sizes[0], stages[0] = 0, a.size, 0
    depth, done = 1, 0
    while depth:
        t = depth - 1
        n = sizes[t]
        if n <= 128:
            partial[done] = _block_sum_span(a, starts[t], n, lo, hi)
            done += 1
            depth -= 1
            continue
        half = n // 2
        half -= half % 8
        if stages[t] < 2:  # push the left, then the right half
            child = starts[t] + (0 if stages[t] == 0 else half)
            size = half if stages[t] == 0 else n - half
            stages[t] += 1
            starts[depth], sizes[depth], stages[depth] = child, size, 0
            depth += 1
        else:
            partial[done - 2] = partial[done - 2] + partial[done - 1]
            done -= 1
            depth -= 1
    return partial[0]


@njit(parallel=True, cache=True, error_model="numpy")
def count_not_finite(flat):
    """How many elements of the 1-D ``flat`` are NaN or ±inf: ``(~np.isfinite(flat)).sum()``
    without the mask, in parallel; input checks of large scans read the array once."""
    n = flat.size
    block = 1 << 16
    total = 0
    for c in prange((n + block - 1) // block):
        bad = 0
        for i in range(c * block, min(n, (c + 1) * block)):
            bad += 0 if abs(flat[i]) < np.inf else 1
        total += bad
    return total


@njit(parallel=True, cache=True, error_model="numpy")
def count_partly_not_finite(flat):
    """How many rows of ``flat`` (N, J) hold NaN or ±inf without being NaN throughout: the
    curves an input check refuses where curves an earlier stage could not fit (NaN rows) pass."""
    n, J = flat.shape
    total = 0
    for i in prange(n):
        nan, bad = 0, 0
        for j in range(J):
            v = flat[i, j]
            nan += 1 if v != v else 0
            bad += 0 if abs(v) < np.inf else 1
        total += 1 if bad > 0 and nan < J else 0
    return total
