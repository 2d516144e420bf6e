"""Arithmetic written so that XLA:CPU compiles it to the same vector code on every ISA."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array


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
