"""Arithmetic written so that XLA:CPU compiles it to the same vector code on every ISA."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

__all__ = []


def divisor_sqrt(x) -> Array:
    """max(sqrt(x), sqrt(tiny)): sqrt(x) for use as a divisor, floored at the root of the
    smallest normal number of x's dtype (exact: 2^-511 in float64).

    XLA rewrites a / sqrt(x) into a * rsqrt(x). Its float64 rsqrt is scalar code on AVX2, so a
    fused loop that contains it does not vectorize at all (the whole RK stage), and an
    approximation refined by Newton steps on AVX-512, so that the bits would depend on the
    CPU. Behind the max, a / divisor_sqrt(x) stays a correctly rounded square root and
    divide. Equal to sqrt(x) for x >= tiny (sqrt is monotonic).
    """
    root_tiny = np.sqrt(jnp.finfo(jnp.result_type(x)).tiny)
    return jnp.maximum(jnp.sqrt(x), root_tiny)


# exp(r) = 1 + r + r^2 q(r) on |r| <= ln(2)/2: q of degree 9, a least-squares fit of
# (expm1(r) - r) / r^2 weighted by r^2 / exp(r) (the relative error it causes in exp) on 4000
# Chebyshev nodes, residuals in extended precision. Its error bound in ulps against numpy is
# asserted by tests/kernels/test_xla_math.py.
_EXP_Q = (
    0.5000000000000012,
    0.16666666666666483,
    0.04166666666651632,
    0.008333333333451447,
    0.0013888888946680454,
    0.0001984126959708485,
    2.4801490344567645e-05,
    2.755750732299647e-06,
    2.7631126020229294e-07,
    2.50246303899458e-08,
)
# ln 2 in two parts (Cody-Waite): _LN2_HI has 32 trailing zero bits, so n * _LN2_HI is exact
# for |n| < 2^21 and x - n * _LN2_HI loses nothing.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
# 1.5 * 2^52: for an integer-valued float n with |n| < 2^51, n + _SHIFT holds n + 2^51 in its
# mantissa, so the low bits of its bit pattern are n as a two's-complement integer.
_SHIFT = 1.5 * 2.0**52
# 2^n is built as 2^(n + _EXTRA) 2^-_EXTRA, so that n down to -1082 (exp(-746)) has a normal
# first factor; the second multiply rounds once into the subnormals (or to 0).
_EXTRA = 60
_EXP_LOWEST = -746.0  # exp(-746) < 2^-1075: rounds to 0


@jax.custom_jvp
def exp_nonpositive(x) -> Array:
    """exp(x) for float64 x <= 0 (positive x is taken as 0), within 1 ulp of numpy's exp.

    XLA's float64 exp is a rational approximation with a divide and a 2^n scaling in four
    multiplies whose integer steps AVX2 lacks (an int64 arithmetic shift, masks) and emulates
    with several instructions each. Here: n = round(x / ln 2), r = x - n ln 2 in two parts
    (Cody-Waite), a polynomial for exp(r) (no divide), and 2^n from the bits of
    n + 1.5 * 2^52 moved into the exponent field by a 64-bit shift: only
    operations that both ISAs have as vector instructions, in the same order on both, so the
    bits are the same on every CPU kind. Edges: exp(0) = 1, -inf -> 0, nan -> nan, x below
    about -745.13 -> 0; results below 2^-1022 are subnormal (or 0 where the CPU flushes them,
    as XLA's CPU runtime does, like its own exp).

    Other dtypes (the float32 option) get XLA's exp of min(x, 0): the bit steps here are
    float64's.

    Parameters
    ----------
    x : array
        Exponent, <= 0.

    Returns
    -------
    array
        exp(x), of x's shape and dtype.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.exp(jnp.minimum(x, 0.0))
    x = jnp.clip(x, _EXP_LOWEST, 0.0)
    n = lax.round(x * (1.0 / np.log(2.0)), lax.RoundingMethod.TO_NEAREST_EVEN)
    r = (x - n * _LN2_HI) - n * _LN2_LO
    q = jnp.full_like(r, _EXP_Q[-1])
    for c in _EXP_Q[-2::-1]:
        q = q * r + c
    p = 1.0 + (r + (r * r) * q)
    bits = lax.bitcast_convert_type(n + (_SHIFT + 1023.0 + _EXTRA), jnp.int64)
    scale = lax.bitcast_convert_type(lax.shift_left(bits, jnp.int64(52)), jnp.float64)
    return (p * scale) * 2.0**-_EXTRA


@exp_nonpositive.defjvp
def _exp_nonpositive_jvp(primals, tangents):
    """d exp(x) = exp(x) dx for x <= 0, 0 where x > 0 is taken as 0 (round and the bit steps
    have no useful derivative of their own)."""
    (x,), (dx,) = primals, tangents
    y = exp_nonpositive(x)
    return y, jnp.where(x <= 0.0, y, 0.0) * dx
