"""Philox4x32-10, the counter-based generator of Random123 (Salmon et al., SC'11), in integer
arithmetic that numpy and jax.numpy evaluate bit for bit alike.

A draw is a pure function of its counter and key: no generator state, so a value depends only
on what it is keyed by (here: seed, grid index, sample index, stream, step), never on the
order, the batch, the chunk or the process that computes it. ``philox4x32`` is checked
against the Random123 known-answer vectors (tests/studies/test_uncertainty.py).

Streams of the counter word c1 (the sweep's draws and the kernels' noise must never share one):
``STREAM_NOISE`` for measurement noise, ``STREAM_SHOCK`` (and the next one) for the directions
of a shock search, ``STREAM_RIG + k`` for the k-th rig field (``RIG_FIELDS`` order). This
module imports without JAX: ``xp`` is numpy or jax.numpy."""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = [
    "STREAM_NOISE",
    "STREAM_RIG",
    "STREAM_SHOCK",
    "NoiseKey",
    "normal_pair",
    "philox4x32",
    "seed_words",
    "uniform53",
]

#: Philox multipliers and Weyl key increments (Random123 philox.h)
M0, M1 = 0xD2511F53, 0xCD9E8D57
W0, W1 = 0x9E3779B9, 0xBB67AE85
_MASK = 0xFFFFFFFF
#: 2^-53: a 53-bit integer times this is a float64 in [0, 1)
_TWO_M53 = 1.0 / 9007199254740992.0

#: counter word c1 of the measurement noise (kernels) and of rig field k (sweep draws)
STREAM_NOISE = 1
#: counter words c1 of a shock search's directions (two blocks: four normal draws)
STREAM_SHOCK = 2
STREAM_RIG = 16


class NoiseKey(NamedTuple):
    """What keys a trajectory's measurement noise: the seed's two key words (0-d uint32) and
    the lane's sample index c2 and grid index c3 (uint32, 0-d or (B,)); the counter word c0
    is the step number, c1 is ``STREAM_NOISE``."""

    k0: Any
    k1: Any
    c2: Any
    c3: Any


def seed_words(seed: int) -> tuple[int, int]:
    """seed_words(seed) -> (k0, k1): the low and high 32 bits of a seed in [0, 2^64)."""
    if not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed = {seed!r} must be in [0, 2**64)")
    return int(seed) & _MASK, (int(seed) >> 32) & _MASK


def philox4x32(counter, key, xp, rounds: int = 10):
    """philox4x32((c0, c1, c2, c3), (k0, k1), xp) -> (x0, x1, x2, x3): Philox4x32-10.

    Parameters
    ----------
    counter : tuple of four uint32 arrays (broadcastable) or ints
        The counter words c0, c1, c2, c3.
    key : tuple of two uint32 arrays or ints
        The key words k0, k1.
    xp : module
        numpy or jax.numpy (the same bits either way).
    rounds : int
        10 for Philox4x32-10.

    Returns
    -------
    tuple of four uint32 arrays
    """
    u32, u64 = xp.uint32, xp.uint64
    c0, c1, c2, c3 = (xp.asarray(c, dtype=u32) for c in counter)
    k0, k1 = (xp.asarray(k, dtype=u64) for k in key)
    m0, m1 = xp.asarray(M0, dtype=u64), xp.asarray(M1, dtype=u64)
    mask = xp.asarray(_MASK, dtype=u64)
    shift = xp.asarray(32, dtype=u64)
    for r in range(rounds):
        # the key of round r is k + r W (mod 2^32), formed in 64 bits: no 32-bit overflow
        kr0 = ((k0 + xp.asarray(r * W0, dtype=u64)) & mask).astype(u32)
        kr1 = ((k1 + xp.asarray(r * W1, dtype=u64)) & mask).astype(u32)
        p0 = m0 * c0.astype(u64)
        p1 = m1 * c2.astype(u64)
        hi0, lo0 = (p0 >> shift).astype(u32), (p0 & mask).astype(u32)
        hi1, lo1 = (p1 >> shift).astype(u32), (p1 & mask).astype(u32)
        c0, c1, c2, c3 = hi1 ^ c1 ^ kr0, lo1, hi0 ^ c3 ^ kr1, lo0
    return c0, c1, c2, c3


def uniform53(a, b, xp):
    """uniform53(a, b, xp) -> float64 in [0, 1) from two uint32 words: the top 53 of their
    64 bits times 2^-53 (every value a multiple of 2^-53, exactly representable)."""
    u64 = xp.uint64
    bits = (a.astype(u64) << xp.asarray(32, dtype=u64)) | b.astype(u64)
    return (bits >> xp.asarray(11, dtype=u64)).astype(xp.float64) * _TWO_M53


def normal_pair(words, xp):
    """normal_pair((x0, x1, x2, x3), xp) -> (z1, z2): two independent N(0, 1) draws from one
    Philox block by the Box-Muller transform, u1 in (0, 1] from (x0, x1), u2 from (x2, x3)."""
    x0, x1, x2, x3 = words
    u1 = 1.0 - uniform53(x0, x1, xp)  # (0, 1]: the log is finite
    u2 = uniform53(x2, x3, xp)
    r = xp.sqrt(-2.0 * xp.log(u1))
    theta = (2.0 * xp.pi) * u2
    return r * xp.cos(theta), r * xp.sin(theta)
