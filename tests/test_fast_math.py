"""fast_math's branch-free functions against NumPy on dense grids and edge cases (compiled and plain Python)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from coopnav_env.filter import fast_math, kernels
from coopnav_env.filter.kinematics import wrap_angle

ANGLE_TOL = 1e-9  # [rad], absolute
RELATIVE_TOL = 1e-9

if kernels.AVAILABLE:
    import numba

    @numba.njit(error_model="numpy")
    def _sin_cos_loop(x: np.ndarray, s: np.ndarray, c: np.ndarray) -> None:
        for i in range(x.size):
            s[i], c[i] = fast_math.sin_cos(x[i])

    @numba.njit(error_model="numpy")
    def _tan_loop(x: np.ndarray, out: np.ndarray) -> None:
        for i in range(x.size):
            out[i] = fast_math.tan(x[i])

    @numba.njit(error_model="numpy")
    def _atan2_loop(y: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
        for i in range(x.size):
            out[i] = fast_math.atan2(y[i], x[i])

    @numba.njit(error_model="numpy")
    def _exp_loop(x: np.ndarray, out: np.ndarray) -> None:
        for i in range(x.size):
            out[i] = fast_math.exp(x[i])

    @numba.njit(error_model="numpy")
    def _wrap_loop(x: np.ndarray, out: np.ndarray) -> None:
        for i in range(x.size):
            out[i] = fast_math.wrap(x[i])


def _plain(name: str) -> Callable[..., float]:
    return fast_math.python_versions[name]  # type: ignore[return-value]


def _sin_cos(x: np.ndarray, compiled: bool) -> tuple[np.ndarray, np.ndarray]:
    if compiled:
        s, c = np.empty_like(x), np.empty_like(x)
        _sin_cos_loop(x, s, c)
        return s, c
    pairs = np.array([_plain("sin_cos")(v) for v in x.tolist()])
    return pairs[:, 0], pairs[:, 1]


def _unary(name: str, x: np.ndarray, compiled: bool) -> np.ndarray:
    if compiled:
        out = np.empty_like(x)
        {"tan": _tan_loop, "exp": _exp_loop, "wrap": _wrap_loop}[name](x, out)
        return out
    return np.array([_plain(name)(v) for v in x.tolist()])


def _atan2(y: np.ndarray, x: np.ndarray, compiled: bool) -> np.ndarray:
    if compiled:
        out = np.empty_like(x)
        _atan2_loop(y, x, out)
        return out
    return np.array([_plain("atan2")(a, b) for a, b in zip(y.tolist(), x.tolist(), strict=True)])


def _modes() -> list[bool]:
    return [False, True] if kernels.AVAILABLE else [False]


def _size(compiled: bool, n: int) -> int:
    return n if compiled else n // 50  # the plain functions run per element in Python


@pytest.mark.parametrize("compiled", _modes())
def test_sin_cos_within_tolerance_over_wide_range(compiled: bool) -> None:
    # The headings of the kernels are within a few pi; far arguments check the pi/2 reduction.
    x = np.concatenate([np.linspace(-4 * np.pi, 4 * np.pi, _size(compiled, 2_000_001)),
                        np.linspace(-1e5, 1e5, _size(compiled, 1_000_001)),
                        np.pi / 4 * np.arange(-400, 401), [0.0, -0.0, 1e-300, -1e-300, np.pi, -np.pi]])  # fmt: skip
    s, c = _sin_cos(x, compiled)
    assert np.abs(s - np.sin(x)).max() < ANGLE_TOL
    assert np.abs(c - np.cos(x)).max() < ANGLE_TOL
    assert np.abs(s - np.sin(x)).max() < 1e-13  # what the series gives (documented)


@pytest.mark.parametrize("compiled", _modes())
def test_tan_relative_error_away_from_poles(compiled: bool) -> None:
    x = np.concatenate([np.linspace(-1.55, 1.55, _size(compiled, 1_000_001)), [0.0, 1e-12, -1e-12, 0.6, -0.6]])
    reference = np.tan(x)
    error = np.abs(_unary("tan", x, compiled) - reference) / np.maximum(np.abs(reference), 1e-300)
    assert error.max() < RELATIVE_TOL


@pytest.mark.parametrize("compiled", _modes())
def test_atan2_within_tolerance_incl_signs_of_zero_and_wrap(compiled: bool) -> None:
    rng = np.random.default_rng(0)
    n = _size(compiled, 2_000_000)
    scale = rng.choice([1e-9, 1.0, 1e6], n)
    y, x = rng.normal(size=n) * scale, rng.normal(size=n) * rng.choice([1e-9, 1.0, 1e6], n)
    ours = _atan2(y, x, compiled)
    assert np.abs(ours - np.arctan2(y, x)).max() < ANGLE_TOL
    # Both sides of the -x axis (the +-pi wrap), the axes, the diagonals, the signs of zero.
    edge_y = np.array([0.0, -0.0, 0.0, -0.0, 1e-300, -1e-300, 1.0, -1.0, 1.0, 1.0, -1.0, 3.0, 5e-324, 1e300])
    edge_x = np.array([0.0, 0.0, -0.0, -0.0, -1.0, -1.0, 0.0, 0.0, 1.0, -1.0, -1.0, 3.0, -1.0, 1e-300])
    expected = np.arctan2(edge_y, edge_x)
    got = _atan2(edge_y, edge_x, compiled)
    assert np.abs(got - expected).max() < ANGLE_TOL
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))
    assert np.all(np.abs(got) <= np.pi)
    assert np.isnan(_atan2(np.array([np.nan, 1.0]), np.array([1.0, np.nan]), compiled)).all()


@pytest.mark.parametrize("compiled", _modes())
def test_exp_relative_error_underflow_and_overflow(compiled: bool) -> None:
    # The normalize kernel's arguments are <= 0 and can be very negative (impossible particles): exp must
    # underflow to 0 smoothly, never NaN.
    x = np.concatenate([np.linspace(-800.0, 720.0, _size(compiled, 3_000_001)), np.linspace(-1.0, 1.0, _size(compiled, 100_001))])
    with np.errstate(over="ignore"):  # inf above ~709.8, as intended
        reference = np.exp(x)
        ours = _unary("exp", x, compiled)
    normal = (reference > 1e-300) & np.isfinite(reference)
    assert (np.abs(ours[normal] - reference[normal]) / reference[normal]).max() < RELATIVE_TOL
    tiny = reference <= 1e-300
    assert np.abs(ours[tiny] - reference[tiny]).max() < 1e-300
    assert np.all(ours[x < -746.0] == 0.0) and np.all(ours[x > 710.0] == np.inf)
    with np.errstate(over="ignore"):
        special = _unary("exp", np.array([-np.inf, np.inf, 0.0, -0.0, -1e308, np.nan]), compiled)
    # exp(0) is exactly 1: the normalize kernel's peak particle keeps weight 1 before the shift, so a row's
    # weights never all underflow to 0.
    np.testing.assert_array_equal(special[:5], [0.0, np.inf, 1.0, 1.0, 0.0])
    assert np.isnan(special[5])


@pytest.mark.parametrize("compiled", _modes())
def test_wrap_is_numpys_wrap_angle(compiled: bool) -> None:
    # Bit for bit where pi - angle is in [-2 pi, 4 pi); within rounding (as an angle) further out.
    near = np.concatenate([np.linspace(-3 * np.pi, 3 * np.pi - 1e-9, _size(compiled, 1_000_001)),
                           [np.pi, -np.pi, 0.0, -0.0, 3 * np.pi - 1e-12]])  # fmt: skip
    np.testing.assert_array_equal(_unary("wrap", near, compiled), wrap_angle(near))
    far = np.concatenate([np.linspace(-1e4, 1e4, _size(compiled, 1_000_001)), [1e6, -1e6, 3 * np.pi, -3 * np.pi - 1.0]])
    ours, reference = _unary("wrap", far, compiled), wrap_angle(far)
    difference = np.abs(ours - reference)
    assert np.minimum(difference, 2 * np.pi - difference).max() < ANGLE_TOL
    assert np.all((ours >= -np.pi) & (ours <= np.pi))


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba kernels")
def test_compiled_and_plain_functions_agree_bitwise() -> None:
    # The same operations in the same order: the compiled loops (vectorized) give the plain Python values.
    x = np.random.default_rng(1).uniform(-10.0, 10.0, 2000)
    for name in ("tan", "exp", "wrap"):
        np.testing.assert_array_equal(_unary(name, x, True), _unary(name, x, False))
    np.testing.assert_array_equal(np.stack(_sin_cos(x, True)), np.stack(_sin_cos(x, False)))
    np.testing.assert_array_equal(_atan2(x[::-1].copy(), x, True), _atan2(x[::-1].copy(), x, False))


@pytest.mark.parametrize("compiled", [True, False])
def test_pairwise_sum_is_numpys_sum_bit_for_bit(compiled: bool) -> None:
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba is not installed")
    pairwise_sum = fast_math.pairwise_sum if compiled else fast_math.python_versions["pairwise_sum"]
    rng = np.random.default_rng(4)
    lengths = [*range(0, 300), 511, 512, 1000, 1024, 1025, 4096, 10007]
    for count in lengths:
        values = rng.standard_normal(count + 5) * 10.0 ** rng.uniform(-8, 8, count + 5)  # rounding in every addition
        for first in (0, 3):
            assert pairwise_sum(values, first, count) == values[first : first + count].sum(), (count, first)
