"""Deterministic low-discrepancy samples over pixel footprint x aperture (4D).

Pattern: the first four dimensions of the Sobol sequence (Joe-Kuo direction
numbers), visited in Gray-code order, with hash-based Owen scrambling
(Burley 2020, "Practical Hash-based Owen Scrambling": the Laine-Karras
permutation applied to the bit-reversed coordinate). Dimensions 0-1 (a
(0, 2)-sequence, the best-stratified pair) are the aperture point
(``renderers.aperture.sample_aperture``), 2-3 the film offset inside the
pixel square, which the film-integrated rays of ``kernel`` often do not
draw. Scrambled Sobol keeps its
stratification in every 2D projection, including the mixed ones (film x,
aperture u1) that a ray's hit point ``x + S u`` depends on; a plain
Kronecker (R4) lattice fails exactly there.

Decorrelation: each pixel and each of its ``SPLITS`` split estimates gets
its own scrambling seeds, a 64-bit hash of (seed, row, column, split).
Neighbouring pixels therefore see unrelated sample sets, so the residual
error is fine per-pixel noise, not the ghost copies that one aperture grid
shared by every pixel leaves at large blur; the splits are independent
randomised-QMC estimates of the same integral, which the error estimate
(``estimate``) needs. Everything is a
pure function of integers: results do not depend on threads or tiling.
"""
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

_BITS = 32
#: Multipliers of the Laine-Karras permutation (Burley 2020, listing 3).
_LAINE_KARRAS = (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6)


def _direction_numbers() -> np.ndarray:
    """Sobol direction numbers for 4 dimensions, 32 bits, stored bit-reversed (LSB = 1/2)."""
    # (degree s, coefficients a, initial m_1..m_s) from Joe & Kuo's new-joe-kuo-6.21201.
    polynomials = [(1, 0, [1]), (2, 1, [1, 3]), (3, 1, [1, 3, 1])]
    table = np.zeros((4, _BITS), np.uint64)
    table[0] = [1 << (_BITS - 1 - k) for k in range(_BITS)]  # van der Corput
    for dim, (degree, coefficients, initial) in enumerate(polynomials, start=1):
        v = [m << (_BITS - 1 - k) for k, m in enumerate(initial)]
        for k in range(degree, _BITS):
            value = v[k - degree] ^ (v[k - degree] >> degree)
            for i in range(1, degree):
                if (coefficients >> (degree - 1 - i)) & 1:
                    value ^= v[k - i]
            v.append(value)
        table[dim] = v
    reversed_table = np.zeros_like(table)
    for dim in range(4):
        for k in range(_BITS):
            reversed_table[dim, k] = int(f"{int(table[dim, k]):032b}"[::-1], 2)
    return reversed_table


SOBOL_REVERSED = _direction_numbers()


@numba.njit(cache=True, inline="always")
def _splitmix64(state):
    z = state + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def scramble_seeds(seed, row, col, split):
    """Four 32-bit Owen-scrambling seeds for one pixel's split estimate (split < 8), as a tuple
    (no allocation: the kernel draws them once per pixel, split and round)."""
    key = _splitmix64(np.uint64(seed))
    key = _splitmix64(key ^ np.uint64(row))
    key = _splitmix64(key ^ (np.uint64(col) << np.uint64(3)) ^ np.uint64(split))
    first = _splitmix64(key)
    second = _splitmix64(first)
    third = _splitmix64(second)
    fourth = _splitmix64(third)
    shift = np.uint64(32)
    return first >> shift, second >> shift, third >> shift, fourth >> shift


@numba.njit(cache=True, inline="always")
def seek(index, state):
    """Set the (bit-reversed) Sobol state to point ``index`` in Gray-code order."""
    gray = index ^ (index >> 1)
    state[:] = 0
    bit = 0
    while gray:
        if gray & 1:
            for dim in range(4):
                state[dim] ^= SOBOL_REVERSED[dim, bit]
        gray >>= 1
        bit += 1


@intrinsic
def _trailing_zeros(typingctx, value):
    """Count of trailing zero bits of an int64 > 0 (one ``tzcnt``; LLVM's cttz)."""
    def codegen(context, builder, signature, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))
    return types.int64(types.int64), codegen


@numba.njit(cache=True, inline="always")
def advance(index, state):
    """Move the state from point ``index - 1`` to point ``index`` (one XOR per dimension): Gray
    code flips the bit numbered by the trailing zeros of ``index`` (> 0)."""
    bit = np.uint64(_trailing_zeros(index))  # unsigned: no negative-index wrap on the table read
    for dim in range(4):
        state[dim] ^= SOBOL_REVERSED[dim, bit]


@intrinsic
def _owen_scrambled(typingctx, reversed_point, seed):
    """Burley's nested uniform scramble of one reversed 32-bit coordinate, as a float in [0, 1).

    In 32-bit arithmetic: ``x = point + seed``, then ``x ^= x * m`` for the four
    Laine-Karras multipliers (an Owen permutation of the reversed bits), then
    the bit reversal back (LLVM's ``bitreverse``, a few instructions where the
    CPU has them) and ``x / 2^32``, exact in float64.
    """
    def codegen(context, builder, signature, args):
        word = ir.IntType(32)
        x = builder.trunc(builder.add(args[0], args[1]), word)
        for multiplier in _LAINE_KARRAS:
            x = builder.xor(x, builder.mul(x, ir.Constant(word, multiplier)))
        unit = builder.uitofp(builder.bitreverse(x), ir.DoubleType())
        return builder.fmul(unit, ir.Constant(ir.DoubleType(), 1.0 / 4294967296.0))
    return types.float64(types.uint64, types.uint64), codegen


@numba.njit(cache=True, inline="always")
def coordinate(state, seeds, dim):
    """Owen-scrambled coordinate ``dim`` of the current point, in [0, 1)."""
    return _owen_scrambled(state[dim], seeds[dim])
