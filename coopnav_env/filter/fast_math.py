"""Branch-free sin, cos, tan, atan2, exp and the angle wrap, for numba loops that the compiler vectorizes.

This llvmlite has no SVML, so each libm call in a particle loop (``math.sin``, ``math.atan2``,
``math.exp``) is a scalar call that keeps the loop from being vectorized. These functions are
arithmetic only (range reduction, a polynomial, selects), inlined into the kernels, so LLVM
can turn a particle loop into AVX-512 code. No fast-math flags: every operation is IEEE, in
the order written, so a value does not depend on the loop it sits in, on the vector width
chosen for it, nor on the thread count.

Accuracy against NumPy (``tests/test_fast_math.py``, dense grids and edge cases): angles
within 1e-9 rad absolute (measured: sin and cos 3e-14, atan2 5e-14, the wrap exact or within
rounding), ``tan`` and ``exp`` within 1e-9 relative (4e-14, 9e-15; ``exp`` above 1e-300,
exactly 0 below about -745). They are not NumPy's last bits: kernels that use them
give slightly different numbers than the libm versions did. The plain Python functions run
without numba (the tests compare both).
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.backend import NUMBA_AVAILABLE

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_FOUR_PI = 4.0 * math.pi
_INV_TWO_PI = 1.0 / (2.0 * math.pi)
_HALF_PI = 0.5 * math.pi
_QUARTER_PI = 0.25 * math.pi
_TWO_OVER_PI = 2.0 / math.pi
# pi / 2 split (fdlibm's pio2_1, pio2_1t): k * _PIO2_HI is exact for |k| < 2^20, so the reduced argument keeps
# its accuracy up to |x| ~ 1e6 rad.
_PIO2_HI = 1.57079632673412561417e00
_PIO2_LO = 6.07710050650619224932e-11
# ln 2 split the same way (fdlibm's ln2_hi, ln2_lo).
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.0 / math.log(2.0)
_TAN_PI_8 = math.tan(math.pi / 8.0)
_EXP_MIN = -746.0  # exp below it is 0 in float64
_EXP_MAX = 710.0  # and above it inf

# atan(t) = t + t z P(z), z = t^2 <= tan(pi/8)^2: Chebyshev fit of (atan(t)/t - 1)/z (mpmath, degree 7,
# error 7e-13 on it, so < 5e-14 rad on atan), highest power first.
_ATAN = (
    0.03295679541870136, -0.06027307460946675, 0.07604800046078292, -0.09084101895346429, 0.11110819716745676,
    -0.142857081103604, 0.19999999949854794, -0.33333333333266196,
)  # fmt: skip


def _sin_cos_reduced(r: float) -> tuple[float, float]:
    # Taylor series of sin to r^13 and cos to r^14 on |r| <= pi/4: truncation below 3e-14 and 1e-15.
    z = r * r
    s = r + r * z * (-1.0 / 6.0 + z * (1.0 / 120.0 + z * (-1.0 / 5040.0 + z * (1.0 / 362880.0 + z * (
        -1.0 / 39916800.0 + z * (1.0 / 6227020800.0))))))
    c = 1.0 - 0.5 * z + z * z * (1.0 / 24.0 + z * (-1.0 / 720.0 + z * (1.0 / 40320.0 + z * (-1.0 / 3628800.0 + z * (
        1.0 / 479001600.0 + z * (-1.0 / 87178291200.0))))))
    return s, c


def sin_cos(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` for ``|x|`` up to ~1e6 [rad]: x reduced by the nearest multiple of pi/2."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    s, c = _sin_cos_reduced(r)
    quadrant = int(k) & 3
    odd = (quadrant & 1) == 1
    sin_x = c if odd else s
    cos_x = s if odd else c
    sin_x = -sin_x if (quadrant & 2) == 2 else sin_x
    cos_x = -cos_x if ((quadrant + 1) & 2) == 2 else cos_x
    return sin_x, cos_x


def sin(x: float) -> float:
    """``sin x`` (see :func:`sin_cos`)."""
    return sin_cos(x)[0]


def tan(x: float) -> float:
    """``tan x`` as the ratio of :func:`sin_cos` (relative error ~1e-15 away from the poles)."""
    s, c = sin_cos(x)
    return s / c


def atan2(y: float, x: float) -> float:
    """``atan2(y, x)`` [rad] in [-pi, pi], with NumPy's signs of zero (``atan2(+-0, -0) = +-pi``, ``(0, 0) = 0``)."""
    ax, ay = abs(x), abs(y)
    steep = ay > ax
    high = ay if steep else ax
    low = ax if steep else ay
    a = low / (high if high > 0.0 else 1.0)  # in [0, 1]
    big = a > _TAN_PI_8  # atan a = pi/4 + atan((a - 1) / (a + 1)), whose argument is in (-0.172, 0]
    t = (a - 1.0) / (a + 1.0) if big else a
    z = t * t
    c0, c1, c2, c3, c4, c5, c6, c7 = _ATAN
    p = c7 + z * (c6 + z * (c5 + z * (c4 + z * (c3 + z * (c2 + z * (c1 + z * c0))))))
    angle = t + t * z * p
    angle = angle + _QUARTER_PI if big else angle
    angle = _HALF_PI - angle if steep else angle
    angle = _PI - angle if math.copysign(1.0, x) < 0.0 else angle
    angle = math.copysign(angle, y)
    return angle if (x == x) & (y == y) else x + y  # a NaN stays NaN (the selects above would drop it)


def _power_of_two(k: int) -> float:
    # 2^k for -1022 <= k <= 1023, from its exponent bits.
    return _bits_to_float((k + 1023) << 52)


def _bits_to_float(bits: int) -> float:
    return float(np.array([bits], dtype=np.int64).view(np.float64)[0])


def exp(x: float) -> float:
    """``e^x``: 0 below about -745, inf above about 709.8, NaN for NaN."""
    x = _EXP_MIN if x < _EXP_MIN else x  # comparisons that let a NaN through
    x = _EXP_MAX if x > _EXP_MAX else x
    k = np.floor(x * _INV_LN2 + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO  # |r| <= ln 2 / 2
    # Taylor series to r^11: truncation below 6e-15 relative.
    p = 1.0 + r * (1.0 + r * (1.0 / 2.0 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (
        1.0 / 5040.0 + r * (1.0 / 40320.0 + r * (1.0 / 362880.0 + r * (1.0 / 3628800.0 + r * (1.0 / 39916800.0)))))))))))
    n = int(k) if k == k else 0  # NaN: any scale, p is NaN
    half = n >> 1  # 2^n as two factors, each a normal number even where e^x is subnormal
    return p * _power_of_two(half) * _power_of_two(n - half)


def wrap(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi) [rad]: :func:`coopnav_env.filter.kinematics.wrap_angle`'s value.

    The same bits as ``kernels._wrap`` for ``pi - angle`` in [-2 pi, 4 pi) (the fold is one exact
    addition there); elsewhere the fold by floor, within rounding of the fmod.
    """
    shifted = _PI - angle
    folded = shifted + _TWO_PI if shifted < 0.0 else shifted
    folded = folded - _TWO_PI if shifted >= _TWO_PI else folded
    far = (shifted < -_TWO_PI) | (shifted >= _FOUR_PI)
    folded = shifted - _TWO_PI * np.floor(shifted * _INV_TWO_PI) if far else folded
    return _PI - folded


def _block_sum(values: np.ndarray, first: int, count: int) -> float:
    # NumPy's sum of a run of at most 128 values: under 8 one after another, else in eight interleaved lanes
    # added up as ((0+1)+(2+3))+((4+5)+(6+7)), then the remainder.
    if count < 8:
        total = 0.0
        for i in range(first, first + count):
            total += values[i]
        return total
    r0, r1, r2, r3 = values[first], values[first + 1], values[first + 2], values[first + 3]
    r4, r5, r6, r7 = values[first + 4], values[first + 5], values[first + 6], values[first + 7]
    whole = first + count - count % 8
    for i in range(first + 8, whole, 8):
        r0, r1, r2, r3 = r0 + values[i], r1 + values[i + 1], r2 + values[i + 2], r3 + values[i + 3]
        r4, r5, r6, r7 = r4 + values[i + 4], r5 + values[i + 5], r6 + values[i + 6], r7 + values[i + 7]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(whole, first + count):
        total += values[i]
    return total


def _split(count: int) -> int:
    # Where NumPy splits a longer run: half its length, rounded down to a multiple of 8.
    half = count // 2
    return half - half % 8


def pairwise_sum(values: np.ndarray, first: int, count: int) -> float:
    """``values[first : first + count].sum()`` to NumPy's bit: its own order of additions for a contiguous float64 run.

    NumPy sums runs of up to 128 values directly (:func:`_block_sum`) and splits longer ones in two
    (:func:`_split`), summing each half so and adding the two. A compiled loop that calls this (no fast-math
    flags) gives the numbers of the NumPy expression it replaces (``np.sum``, ``np.mean`` along a contiguous
    row), not merely close ones. The halves are walked with an explicit stack: numba cannot cache a recursive
    function.
    """
    if count <= 128:
        return _block_sum(values, first, count)
    starts, sizes = np.empty(64, dtype=np.int64), np.empty(64, dtype=np.int64)
    lefts, left_done = np.empty(64), np.zeros(64, dtype=np.bool_)
    depth = 0
    starts[0], sizes[0] = first, count
    while True:
        while sizes[depth] > 128:  # down the left halves
            left_done[depth] = False
            starts[depth + 1], sizes[depth + 1] = starts[depth], _split(sizes[depth])
            depth += 1
        value = _block_sum(values, starts[depth], sizes[depth])
        while True:  # up, until a node whose right half is still to sum
            depth -= 1
            if depth < 0:
                return value
            if not left_done[depth]:
                lefts[depth], left_done[depth] = value, True
                half = _split(sizes[depth])
                starts[depth + 1], sizes[depth + 1] = starts[depth] + half, sizes[depth] - half
                depth += 1
                break
            value = lefts[depth] + value


# The plain functions, for the tests' comparison without the compiler.
python_versions = {"sin_cos": sin_cos, "tan": tan, "atan2": atan2, "exp": exp, "wrap": wrap, "pairwise_sum": pairwise_sum}

if NUMBA_AVAILABLE:
    import numba
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic
    def _bits_to_float_intrinsic(typingctx: object, bits: types.Type) -> object:
        # The int64's bits as a float64 (a register move, vectorizable; numba has no scalar view).
        def codegen(context: object, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
            return builder.bitcast(args[0], ir.DoubleType())

        return types.float64(types.int64), codegen

    _bits_to_float = _bits_to_float_intrinsic  # type: ignore[assignment]
    _sin_cos_reduced = numba.njit(cache=True, inline="always")(_sin_cos_reduced)
    _power_of_two = numba.njit(cache=True, inline="always")(_power_of_two)
    sin_cos = numba.njit(cache=True, inline="always")(sin_cos)
    sin = numba.njit(cache=True, inline="always")(sin)
    tan = numba.njit(cache=True, inline="always", error_model="numpy")(tan)
    atan2 = numba.njit(cache=True, inline="always", error_model="numpy")(atan2)
    exp = numba.njit(cache=True, inline="always")(exp)
    wrap = numba.njit(cache=True, inline="always")(wrap)
    _block_sum = numba.njit(cache=True, inline="always")(_block_sum)
    _split = numba.njit(cache=True, inline="always")(_split)
    pairwise_sum = numba.njit(cache=True)(pairwise_sum)
