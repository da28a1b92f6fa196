"""numba kernels of resampling: systematic resampling with roughening in one pass, row gathers, normal draws.

Split from :mod:`.kernels` (whose estimate kernel and angle wrap they reuse); the same
conventions: random draws through the caller's ``np.random.Generator`` in the order of the
numpy code, so both backends follow one random sequence.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.filter.kernels import AVAILABLE, _pose_mean_row, _wrap

if AVAILABLE:
    import numba


def _resample_roughen(
    particles: np.ndarray, log_weights: np.ndarray, ess: np.ndarray, threshold: float, rng: np.random.Generator,
    log_uniform: float, uniform: float, factor: float, min_var: np.ndarray, resampled: np.ndarray,
) -> None:
    # ParticleFilter.resample (systematic) of the rows with ess < threshold, then roughen of them, drawing in
    # their order: every row's offset, then each row's (M, 3) normals. log_uniform, uniform: log 1/M and 1/M as
    # np.exp gives it; factor: scale * bandwidth (0: no roughening); min_var (3,): the kernel's variance floor.
    # The Cholesky factor is written out for 3 x 3 and L z summed in order: LAPACK and BLAS may round
    # differently (last bit), so the jitter is the numpy one's to rounding, not to the bit.
    n_particles = log_weights.shape[1]
    chosen = np.flatnonzero(ess < threshold)
    resampled[:] = ess < threshold
    if chosen.size == 0:
        return
    offsets = np.empty(chosen.size)
    for r in range(chosen.size):
        offsets[r] = rng.random()
    weights = np.exp(log_weights[chosen])
    indexes = np.empty((chosen.size, n_particles), dtype=np.int64)
    systematic_resample_rows(weights, offsets, indexes)
    gather_rows(particles, chosen, indexes)
    log_weights[chosen] = log_uniform
    if factor <= 0.0:
        return
    flat, mean, cov = np.full((1, n_particles), uniform), np.empty((1, 3)), np.empty((1, 3, 3))
    for r in range(chosen.size):
        b = chosen[r]
        _pose_mean_row(particles, b, flat, 0, 0.0, mean, cov, 0)
        c = cov[0]
        l00 = math.sqrt(c[0, 0] + min_var[0])
        l10, l20 = c[1, 0] * (1.0 / l00), c[2, 0] * (1.0 / l00)
        l11 = math.sqrt(c[1, 1] + min_var[1] - l10 * l10)
        l21 = (c[2, 1] - l20 * l10) * (1.0 / l11)
        l22 = math.sqrt(c[2, 2] + min_var[2] - (l20 * l20 + l21 * l21))
        for m in range(n_particles):
            z0, z1, z2 = rng.standard_normal(), rng.standard_normal(), rng.standard_normal()
            particles[b, m, 0] += factor * (z0 * l00)
            particles[b, m, 1] += factor * (z0 * l10 + z1 * l11)
            particles[b, m, 2] = _wrap(particles[b, m, 2] + factor * (z0 * l20 + z1 * l21 + z2 * l22))


def _systematic_resample_rows(weights: np.ndarray, offsets: np.ndarray, indexes: np.ndarray) -> None:
    # One merge walk per row over the cumulative weights and the M evenly spaced pointers.
    n_rows, n_particles = weights.shape
    for b in range(n_rows):
        cumulative = weights[b, 0]
        j = 0
        for m in range(n_particles):
            position = (m + offsets[b]) / n_particles
            while cumulative <= position and j < n_particles - 1:
                j += 1
                cumulative += weights[b, j]
            indexes[b, m] = j


def _gather_rows(particles: np.ndarray, rows: np.ndarray, indexes: np.ndarray) -> None:
    # particles[rows[r]] = particles[rows[r]][indexes[r]], through one row-sized buffer.
    n_particles = particles.shape[1]
    buffer = np.empty((n_particles, 3))
    for r in range(rows.shape[0]):
        b = rows[r]
        for m in range(n_particles):
            source = indexes[r, m]
            buffer[m, 0] = particles[b, source, 0]
            buffer[m, 1] = particles[b, source, 1]
            buffer[m, 2] = particles[b, source, 2]
        particles[b, :, :] = buffer


def _fill_standard_normal(rng: np.random.Generator, flat: np.ndarray) -> None:
    for i in range(flat.shape[0]):
        flat[i] = rng.standard_normal()


# From this many draws on, numba's inlined generator beats NumPy's fill loop (~5 against ~10 ns a draw) by
# more than the ~8 us it costs to pass a Generator into a compiled function.
FILL_MIN_DRAWS = 2048


def standard_normal(rng: np.random.Generator, out: np.ndarray) -> np.ndarray:
    """``rng.standard_normal(out=out)``: the same draws (numba's Generator reproduces NumPy's stream),
    compiled when ``out`` is large, C-contiguous float64. Returns ``out``."""
    if AVAILABLE and out.size >= FILL_MIN_DRAWS and out.flags.c_contiguous and out.dtype == np.float64:
        fill_standard_normal(rng, out.reshape(-1))  # a view: out is contiguous
    else:
        rng.standard_normal(out=out)
    return out


if AVAILABLE:
    systematic_resample_rows = numba.njit(cache=True)(_systematic_resample_rows)
    gather_rows = numba.njit(cache=True)(_gather_rows)
    resample_roughen = numba.njit(cache=True)(_resample_roughen)
    fill_standard_normal = numba.njit(cache=True)(_fill_standard_normal)
else:  # pragma: no cover
    systematic_resample_rows = _systematic_resample_rows  # type: ignore[assignment]
    gather_rows = _gather_rows  # type: ignore[assignment]
    resample_roughen = _resample_roughen  # type: ignore[assignment]
    fill_standard_normal = _fill_standard_normal  # type: ignore[assignment]
