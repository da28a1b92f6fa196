"""numba kernels of resampling: systematic resampling with roughening in one pass, row gathers, normal draws.

Split from :mod:`.kernels` (whose estimate kernel and angle wrap they reuse); the same
conventions: random draws through the caller's ``np.random.Generator`` in the order of the
numpy code, so both backends follow one random sequence.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from coopnav_env.filter import fast_math
from coopnav_env.filter.kernels import AVAILABLE, _pose_mean_row, _wrap

if AVAILABLE:
    import numba
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic
    from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r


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
    draws = np.empty((1, 3 * n_particles))
    for r in range(chosen.size):
        for i in range(3 * n_particles):  # pose by pose, (x, y, heading): the order of the numpy code's (M, 3) draws
            draws[0, i] = rng.standard_normal()
        _roughen_row(particles, chosen[r], draws, 0, factor, min_var, 1.0, flat, mean, cov)


def _roughen_rows(
    particles: np.ndarray, rows: np.ndarray, draws: np.ndarray, factor: float, min_var: np.ndarray, uniform: float,
    shrink: float,
) -> None:
    # ParticleFilter.roughen of the resampled filters rows (R,) by the standard normals draws (R, 3 M) (pose by pose),
    # in place: each cloud's covariance under equal weights uniform (1/M), its kernel, the shrinkage towards the
    # mean (shrink < 1; 1: none), the jitter, the heading wrap.
    flat, mean, cov = np.full((1, particles.shape[1]), uniform), np.empty((1, 3)), np.empty((1, 3, 3))
    for r in range(rows.shape[0]):
        _roughen_row(particles, rows[r], draws, r, factor, min_var, shrink, flat, mean, cov)


def _roughen_row(
    particles: np.ndarray, b: int, draws: np.ndarray, r: int, factor: float, min_var: np.ndarray, shrink: float,
    flat: np.ndarray, mean: np.ndarray, cov: np.ndarray,
) -> None:
    # Filter b's cloud plus factor * L z, L the Cholesky factor of its covariance (under the weights flat (1, M))
    # plus diag(min_var), z the row r of draws; with shrink < 1 each particle first moves to mean + shrink * (its
    # offset from the mean), heading offsets wrapped. The Cholesky factor is written out for 3 x 3 and L z summed
    # in order: LAPACK and BLAS may round differently (last bit), so the jitter is the numpy one's to rounding.
    _pose_mean_row(particles, b, flat, 0, 0.0, mean, cov, 0)
    if shrink < 1.0:
        mx, my, mtheta = mean[0, 0], mean[0, 1], mean[0, 2]
        for m in range(particles.shape[1]):
            particles[b, m, 0] = mx + shrink * (particles[b, m, 0] - mx)
            particles[b, m, 1] = my + shrink * (particles[b, m, 1] - my)
            particles[b, m, 2] = mtheta + shrink * _wrap(particles[b, m, 2] - mtheta)
    c = cov[0]
    l00 = math.sqrt(c[0, 0] + min_var[0])
    l10, l20 = c[1, 0] * (1.0 / l00), c[2, 0] * (1.0 / l00)
    l11 = math.sqrt(c[1, 1] + min_var[1] - l10 * l10)
    l21 = (c[2, 1] - l20 * l10) * (1.0 / l11)
    l22 = math.sqrt(c[2, 2] + min_var[2] - (l20 * l20 + l21 * l21))
    for m in range(particles.shape[1]):
        z0, z1, z2 = draws[r, 3 * m], draws[r, 3 * m + 1], draws[r, 3 * m + 2]
        particles[b, m, 0] += factor * (z0 * l00)
        particles[b, m, 1] += factor * (z0 * l10 + z1 * l11)
        particles[b, m, 2] = _wrap(particles[b, m, 2] + factor * (z0 * l20 + z1 * l21 + z2 * l22))


def _systematic_resample_rows(weights: np.ndarray, offsets: np.ndarray, indexes: np.ndarray) -> None:
    # Per row, the merge walk of the cumulative weights against the M evenly spaced pointers
    # p_m = (m + offset) / M: index m gets the first j with cumulative[j] > p_m (at most M - 1). The walk's
    # exit branch is a coin flip per particle, so it is done without it: for each j < M - 1 the count
    # L_j of pointers below cumulative[j] (a guess from cumulative[j] * M, settled by the walk's own
    # comparisons, whose loops almost never run), and index m = #{j : L_j <= m}, a running count. The same
    # prefix sums and comparisons as the walk: the same indexes.
    n_rows, n_particles = weights.shape
    cumulative = np.empty(n_particles)
    starts = np.zeros(n_particles + 1, dtype=np.int64)  # starts[k]: how many j have L_j == k
    for b in range(n_rows):
        offset = offsets[b]
        total = weights[b, 0]
        cumulative[0] = total
        for j in range(1, n_particles):
            total += weights[b, j]
            cumulative[j] = total
        starts[:] = 0
        for j in range(n_particles - 1):
            level = cumulative[j]
            below = min(max(math.ceil(level * n_particles - offset), 0), n_particles)
            while below > 0 and not ((below - 1 + offset) / n_particles < level):
                below -= 1
            while below < n_particles and (below + offset) / n_particles < level:
                below += 1
            starts[below] += 1
        count = 0
        for m in range(n_particles):
            count += starts[m]
            indexes[b, m] = count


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


def _ess_rows(weights: np.ndarray, ess: np.ndarray) -> None:
    # resampling.effective_sample_size's expression per row, each operation as NumPy does it (a product, a
    # difference, a square, then its pairwise sum): the same bits. The resampling decision sits on ties with
    # tempering's bound (both 0.5 M by default), so an ESS that is only close would move trajectories.
    n_rows, m = weights.shape
    squares = np.empty(m)
    for r in range(n_rows):
        for i in range(m):
            spread = weights[r, i] * m - 1.0
            squares[i] = spread * spread
        ess[r] = m / (1.0 + fast_math.pairwise_sum(squares, 0, m) / m)


def _finish_resampling(
    particles: np.ndarray, log_weights: np.ndarray, weights: np.ndarray, ess: np.ndarray, speed_scale: np.ndarray,
    rows: np.ndarray, indexes: np.ndarray, log_uniform: float, uniform: float,
) -> None:
    # After the resampling indexes of rows (R,): their particles and (speed_scale of zero rows: none) speed scales
    # gathered, their log weights log_uniform, weights uniform (1/M as np.exp gives it) and ESS that of equal weights.
    gather_rows(particles, rows, indexes)
    n_particles = particles.shape[1]
    if speed_scale.shape[0] > 0:
        buffer = np.empty(n_particles)
        for r in range(rows.shape[0]):
            b = rows[r]
            for m in range(n_particles):
                buffer[m] = speed_scale[b, indexes[r, m]]
            speed_scale[b, :] = buffer
    for r in range(rows.shape[0]):
        log_weights[rows[r], :] = log_uniform
        weights[rows[r], :] = uniform
    if rows.shape[0] > 0:
        equal = np.empty(1)
        ess_rows(weights[rows[0] : rows[0] + 1], equal)
        for r in range(rows.shape[0]):
            ess[rows[r]] = equal[0]


def _jitter_constant_rows(
    constants: np.ndarray, rows: np.ndarray, bandwidth: float, prior_std: np.ndarray, draws: np.ndarray, shrink: float
) -> None:
    # particle_filter.jitter_particle_constants' numpy expression row by row, each operation as NumPy does it (the
    # mean and the variance by its pairwise sums, the product bandwidth * spread first, no fused multiply-add):
    # the same bits.
    n_particles = constants.shape[1]
    row, squares = np.empty(n_particles), np.empty(n_particles)
    for r in range(rows.shape[0]):
        b = rows[r]
        for m in range(n_particles):
            row[m] = constants[b, m]
        mean = fast_math.pairwise_sum(row, 0, n_particles) / n_particles
        for m in range(n_particles):
            offset = row[m] - mean
            squares[m] = offset * offset
        std = math.sqrt(fast_math.pairwise_sum(squares, 0, n_particles) / n_particles)
        floor = 0.1 * prior_std[r]
        spread = std if (std >= floor or std != std) else floor  # np.maximum (a NaN wins)
        spread = floor if floor != floor else spread
        scaled = bandwidth * spread
        for m in range(n_particles):
            value = mean + shrink * (row[m] - mean) if shrink < 1.0 else row[m]
            constants[b, m] = value + scaled * draws[r, m]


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


PCG64_MULTIPLIER = (2549297995355413924 << 64) + 4865540595714422341
"""NumPy's PCG64 LCG multiplier (``PCG_DEFAULT_MULTIPLIER_128``)."""


# pcg64_state starts with the pointer to the words in every NumPy from 1.17 to 2.x (read only there: a changed
# struct could make the pointer read below point anywhere, before the words could be checked).
_PCG64_LAYOUT_KNOWN = np.lib.NumpyVersion(np.__version__) < "3.0.0"


def pcg64_words_address(bit_generator: np.random.BitGenerator) -> int:
    """Address of a PCG64's 128-bit ``state`` and ``inc`` (native little-endian words), or 0 if not verified so.

    NumPy's ``pcg64_state`` holds a pointer to them; built with native 128-bit integers (gcc, clang on
    64-bit) they are ``state`` low word, high word, then ``inc``. The words are read back and compared
    with ``bit_generator.state``: any other layout (the emulated one stores the high word first), or
    another bit generator, gives 0 and the draws go through the generator's own functions.
    """
    if type(bit_generator) is not np.random.PCG64 or not _PCG64_LAYOUT_KNOWN:
        return 0
    address = ctypes.c_uint64.from_address(bit_generator.ctypes.state_address).value
    low, high, inc_low, inc_high = (ctypes.c_uint64.from_address(address + 8 * i).value for i in range(4))
    expected = bit_generator.state["state"]
    if (high << 64) | low != expected["state"] or (inc_high << 64) | inc_low != expected["inc"]:
        return 0
    return address


def generator_handles(rngs: Sequence[np.random.Generator]) -> np.ndarray:
    """``(E, 4)`` uint64 per generator: its bit generator's state address, ``next_uint64`` and ``next_double``
    functions, and :func:`pcg64_words_address` (0: not a PCG64 of the native layout).

    What :func:`fill_normal_blocks` draws through, instead of the generators themselves: passing a
    Generator into a compiled function costs ~10 us (typing it, reading its ctypes interface), its
    addresses ~0.1 us. For a PCG64 the kernel steps its 128-bit state itself (the arithmetic of
    ``pcg64_next64``, so the same stream), held in registers over a block, instead of calling
    ``next_uint64`` through its address per draw. Valid while the generators live (the caller keeps them).
    """
    handles = np.empty((len(rngs), 4), dtype=np.uint64)
    for e, rng in enumerate(rngs):
        interface = rng.bit_generator.ctypes
        handles[e, 0] = interface.state_address
        handles[e, 1] = ctypes.cast(interface.next_uint64, ctypes.c_void_p).value or 0
        handles[e, 2] = ctypes.cast(interface.next_double, ctypes.c_void_p).value or 0
        handles[e, 3] = pcg64_words_address(rng.bit_generator)
    return handles


# Handles by the generators' identities; each entry keeps its generators alive, so their ids are not reused.
_HANDLES: dict[tuple[int, ...], tuple[tuple[np.random.Generator, ...], np.ndarray]] = {}
_MAX_HANDLES = 256


def handles_for(rngs: Sequence[np.random.Generator]) -> np.ndarray:
    """:func:`generator_handles` of ``rngs``, kept for the next call with the same generators (read-only)."""
    key = tuple(map(id, rngs))
    known = _HANDLES.get(key)
    if known is None:
        if len(_HANDLES) >= _MAX_HANDLES:
            _HANDLES.clear()
        known = (tuple(rngs), generator_handles(rngs))
        known[1].setflags(write=False)
        _HANDLES[key] = known
    return known[1]


def _standard_normal(handle: np.ndarray) -> float:
    # NumPy's ziggurat (random_standard_normal: 256 layers, its tables), drawn through the bit generator's own
    # functions, so the draws and the generator's state after them are those of rng.standard_normal().
    state, next_uint64, next_double = handle[0], handle[1], handle[2]
    while True:
        r = _call_uint64(next_uint64, state)
        idx = r & 0xFF
        r >>= 8
        rabs = (r >> 1) & 0x000FFFFFFFFFFFFF
        x = rabs * wi_double[idx]
        if r & 0x1:
            x = -x
        if rabs < ki_double[idx]:
            return x
        if idx == 0:  # the tail beyond the last layer
            while True:
                xx = -ziggurat_nor_inv_r * math.log1p(-_call_double(next_double, state))
                yy = -math.log1p(-_call_double(next_double, state))
                if yy + yy > xx * xx:
                    return -(ziggurat_nor_r + xx) if (rabs >> 8) & 0x1 else ziggurat_nor_r + xx
        elif (fi_double[idx - 1] - fi_double[idx]) * _call_double(next_double, state) + fi_double[idx] < math.exp(-0.5 * x * x):
            return x


_MULTIPLIER_LOW = np.uint64(PCG64_MULTIPLIER & (2**64 - 1))
_MULTIPLIER_HIGH = np.uint64(PCG64_MULTIPLIER >> 64)
_ONE, _ZERO, _SIXTY_FOUR, _SIXTY_THREE, _FIFTY_EIGHT, _ELEVEN = (np.uint64(v) for v in (1, 0, 64, 63, 58, 11))


def _pcg64_step(low: Any, high: Any, inc_low: Any, inc_high: Any) -> tuple[Any, Any, Any]:
    # pcg64_next64 on a state held in two 64-bit words: state = state * multiplier + inc (mod 2^128), then the
    # XSL-RR output rotr64(high ^ low, state >> 122). Returns the new words and the output.
    new_low = low * _MULTIPLIER_LOW + inc_low
    carry = _ONE if new_low < inc_low else _ZERO
    new_high = _multiply_high(low, _MULTIPLIER_LOW) + low * _MULTIPLIER_HIGH + high * _MULTIPLIER_LOW + inc_high + carry
    mixed = new_high ^ new_low
    rotation = new_high >> _FIFTY_EIGHT
    return new_low, new_high, (mixed >> rotation) | (mixed << ((_SIXTY_FOUR - rotation) & _SIXTY_THREE))


def _pcg64_standard_normal(low: Any, high: Any, inc_low: Any, inc_high: Any) -> tuple[float, Any, Any]:
    # _standard_normal's ziggurat on a PCG64 whose state is in locals (next_double = (next64 >> 11) * 2^-53):
    # the draw and the new state words.
    while True:
        low, high, r = _pcg64_step(low, high, inc_low, inc_high)
        idx = r & 0xFF
        r >>= 8
        rabs = (r >> 1) & 0x000FFFFFFFFFFFFF
        # rabs < 2^52 converts exactly as a signed integer (one instruction, where uint64 needs several). The sign
        # is a select of the negation (a flip of the sign bit, no branch; 2.7 against 3.7 ns a draw where a factor
        # 1 - 2 s cost a conversion and two products): the same bits.
        magnitude = np.int64(rabs) * wi_double[idx]
        x = -magnitude if r & 0x1 else magnitude
        if rabs < ki_double[idx]:
            return x, low, high
        if idx == 0:  # the tail beyond the last layer
            while True:
                low, high, u = _pcg64_step(low, high, inc_low, inc_high)
                xx = -ziggurat_nor_inv_r * math.log1p(-((u >> _ELEVEN) * (1.0 / 9007199254740992.0)))
                low, high, u = _pcg64_step(low, high, inc_low, inc_high)
                yy = -math.log1p(-((u >> _ELEVEN) * (1.0 / 9007199254740992.0)))
                if yy + yy > xx * xx:
                    return (-(ziggurat_nor_r + xx) if (rabs >> 8) & 0x1 else ziggurat_nor_r + xx), low, high
        else:
            low, high, u = _pcg64_step(low, high, inc_low, inc_high)
            if (fi_double[idx - 1] - fi_double[idx]) * ((u >> _ELEVEN) * (1.0 / 9007199254740992.0)) + fi_double[idx] \
                    < math.exp(-0.5 * x * x):
                return x, low, high


def _fill_pcg64_rows(words: Any, block: np.ndarray, first_row: int, end_row: int) -> None:
    # Rows first_row .. end_row of block from the PCG64 whose words are at address ``words``: the state is read
    # once, kept in registers over the rows (a store per draw would chain every draw through memory), written back.
    low, high = _load_word(words, 0), _load_word(words, 1)
    inc_low, inc_high = _load_word(words, 2), _load_word(words, 3)
    flat = block.reshape(block.size)  # C-contiguous: the rows are one run (a 1-d loop: ~4 against ~7 ns a draw)
    for k in range(first_row * block.shape[1], end_row * block.shape[1]):
        flat[k], low, high = _pcg64_standard_normal(low, high, inc_low, inc_high)
    _store_word(words, 0, low)
    _store_word(words, 1, high)


def _fill_normal_blocks(handles: np.ndarray, bounds: np.ndarray, first: np.ndarray, second: np.ndarray) -> None:
    # For generator g: rows bounds[g] .. bounds[g + 1] of first (R, L1), then those rows of second (R, L2), in
    # row-major order: the draws of rng.standard_normal(out=first[part]), then of (out=second[part]).
    for g in range(handles.shape[0]):
        for block in (first, second):
            if handles[g, 3] != 0:  # a PCG64 of known layout: its state stepped inline
                _fill_pcg64_rows(handles[g, 3], block, bounds[g], bounds[g + 1])
                continue
            for r in range(bounds[g], bounds[g + 1]):
                for i in range(block.shape[1]):
                    block[r, i] = _standard_normal(handles[g])


def _check_blocks(handles: np.ndarray, bounds: np.ndarray, caller: str) -> None:
    """Raise unless ``bounds`` has one entry per generator and one more, and the kernels are compiled."""
    if len(bounds) != len(handles) + 1:
        raise ValueError(f"bounds needs one entry per generator and one more ({len(handles) + 1}), got {len(bounds)}")
    if not AVAILABLE:  # pragma: no cover - numba is a core dependency
        raise RuntimeError(f"{caller} needs numba")


def fill_normal_blocks(
    handles: np.ndarray, bounds: np.ndarray, first: np.ndarray, second: np.ndarray | None = None
) -> None:
    """Standard normals from several generators in one call (``handles``: :func:`generator_handles`, ``(G, 3)``).

    Generator g fills rows ``bounds[g] .. bounds[g + 1]`` of ``first (R, L1)``, then the same rows of
    ``second (R, L2)`` (optional): the values and generator states of ``rng.standard_normal(out=...)``
    on those blocks in that order. Both arrays C-contiguous float64.
    """
    if second is None:
        second = np.empty((first.shape[0], 0))
    for name, block in (("first", first), ("second", second)):
        if block.ndim != 2 or block.dtype != np.float64 or not block.flags.c_contiguous:
            raise ValueError(f"{name} must be a C-contiguous 2-d float64 array, got {block.dtype} {block.shape}")
    _check_blocks(handles, bounds, "fill_normal_blocks")
    fill_normal_blocks_kernel(handles, np.asarray(bounds, dtype=np.int64), first, second)


def _fill_uniform_blocks(handles: np.ndarray, bounds: np.ndarray, out: np.ndarray) -> None:
    # For generator g: entries bounds[g] .. bounds[g + 1] of out, each through the bit generator's next_double (what
    # rng.random(out=...) calls per entry).
    for g in range(handles.shape[0]):
        for k in range(bounds[g], bounds[g + 1]):
            out[k] = _call_double(handles[g, 2], handles[g, 0])


def fill_uniform_blocks(handles: np.ndarray, bounds: np.ndarray, out: np.ndarray) -> None:
    """Uniform draws in [0, 1) from several generators in one call (``handles``: :func:`generator_handles`).

    Generator g fills ``out[bounds[g] : bounds[g + 1]]`` (``out (R,)`` float64): the values and generator
    states of ``rng.random(bounds[g + 1] - bounds[g])``.
    """
    if out.ndim != 1 or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous 1-d float64 array, got {out.dtype} {out.shape}")
    _check_blocks(handles, bounds, "fill_uniform_blocks")
    fill_uniform_blocks_kernel(handles, np.asarray(bounds, dtype=np.int64), out)


if AVAILABLE:

    def _bit_call(return_type: types.Type, llvm_return: ir.Type) -> Any:
        @intrinsic
        def call(typingctx: object, function: types.Type, state: types.Type) -> object:
            # Calls the C function at address ``function`` with the pointer ``state``, as numba's own Generator does.
            def codegen(context: object, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
                void_ptr = ir.IntType(8).as_pointer()
                fn = builder.inttoptr(args[0], ir.FunctionType(llvm_return, [void_ptr]).as_pointer())
                return builder.call(fn, [builder.inttoptr(args[1], void_ptr)])

            return return_type(types.uint64, types.uint64), codegen

        return call

    @intrinsic
    def _multiply_high_intrinsic(typingctx: object, a: types.Type, b: types.Type) -> object:
        # The high 64 bits of the 128-bit product a * b (one mul on x86-64).
        def codegen(context: object, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
            i64, i128 = ir.IntType(64), ir.IntType(128)
            product = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
            return builder.trunc(builder.lshr(product, ir.Constant(i128, 64)), i64)

        return types.uint64(types.uint64, types.uint64), codegen

    @intrinsic
    def _load_word_intrinsic(typingctx: object, address: types.Type, index: types.Type) -> object:
        # The uint64 at address + 8 * index.
        def codegen(context: object, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
            words = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
            return builder.load(builder.gep(words, [args[1]]))

        return types.uint64(types.uint64, types.int64), codegen

    @intrinsic
    def _store_word_intrinsic(typingctx: object, address: types.Type, index: types.Type, value: types.Type) -> object:
        # Store the uint64 value at address + 8 * index.
        def codegen(context: Any, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
            words = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
            builder.store(args[2], builder.gep(words, [args[1]]))
            return context.get_dummy_value()

        return types.none(types.uint64, types.int64, types.uint64), codegen

    _multiply_high: Any = _multiply_high_intrinsic
    _load_word: Any = _load_word_intrinsic
    _store_word: Any = _store_word_intrinsic
    _call_uint64: Any = _bit_call(types.uint64, ir.IntType(64))
    _call_double: Any = _bit_call(types.float64, ir.DoubleType())
    _standard_normal = numba.njit(cache=True, inline="always")(_standard_normal)
    _pcg64_step = numba.njit(cache=True, inline="always")(_pcg64_step)
    _pcg64_standard_normal = numba.njit(cache=True, inline="always")(_pcg64_standard_normal)
    _fill_pcg64_rows = numba.njit(cache=True)(_fill_pcg64_rows)
    fill_normal_blocks_kernel = numba.njit(cache=True)(_fill_normal_blocks)
    fill_uniform_blocks_kernel = numba.njit(cache=True)(_fill_uniform_blocks)
    systematic_resample_rows = numba.njit(cache=True, error_model="numpy")(_systematic_resample_rows)
    gather_rows = numba.njit(cache=True)(_gather_rows)
    ess_rows = numba.njit(cache=True)(_ess_rows)
    finish_resampling = numba.njit(cache=True)(_finish_resampling)
    jitter_constant_rows = numba.njit(cache=True)(_jitter_constant_rows)
    _roughen_row = numba.njit(cache=True, error_model="numpy")(_roughen_row)
    resample_roughen = numba.njit(cache=True, error_model="numpy")(_resample_roughen)  # as its inlined kernels
    roughen_rows = numba.njit(cache=True, error_model="numpy")(_roughen_rows)
    fill_standard_normal = numba.njit(cache=True)(_fill_standard_normal)
else:  # pragma: no cover
    systematic_resample_rows = _systematic_resample_rows  # type: ignore[assignment]
    gather_rows = _gather_rows  # type: ignore[assignment]
    ess_rows = _ess_rows  # type: ignore[assignment]
    finish_resampling = _finish_resampling  # type: ignore[assignment]
    jitter_constant_rows = _jitter_constant_rows  # type: ignore[assignment]
    resample_roughen = _resample_roughen  # type: ignore[assignment]
    roughen_rows = _roughen_rows  # type: ignore[assignment]
    fill_standard_normal = _fill_standard_normal  # type: ignore[assignment]
