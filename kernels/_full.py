"""Full model (6)-(7): two compound pendulums, state y = (phi1, v1, phi2, v2) on axis 0.

phi in rad, v in rad/s, t in s, currents i1, i2 in A. ``sgn`` of (7) is replaced by a smooth
sign of width friction_eps that tends to sgn(v) as friction_eps -> 0: tanh(v / eps) (the
default) or the algebraic v / sqrt(v^2 + eps^2) (``FRICTION_SMOOTHINGS``; cheaper: one square root
and divide instead of XLA's rational tanh, benchmarks/RESULTS.md).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ._names import FRICTION_SMOOTHINGS
from ._params import ModelParams
from ._xla_math import divisor_sqrt, exp_nonpositive

__all__ = ["full_forces", "full_rhs", "smooth_sgn"]


def smooth_sgn(v: Array, eps, smoothing: str = "tanh") -> Array:
    """smooth_sgn(v, eps, smoothing="tanh") -> the smooth sign that replaces sgn in (7).

    "tanh": tanh(v / eps); "algebraic": u / sqrt(u^2 + 1) with u = v / eps, i.e.
    v / sqrt(v^2 + eps^2). Both are odd, within [-1, 1] and tend to sgn(v) as eps -> 0 (the
    algebraic one more slowly: 1 - |.| falls as eps^2 / (2 v^2) instead of exponentially).
    Written with v * (1/eps): with a uniform eps the reciprocal is one scalar divide per step
    instead of a divide per lane and RK stage (XLA does not rewrite x / c itself).

    Parameters
    ----------
    v : array
        Angular velocity, rad/s.
    eps : float or array
        Width, rad/s (friction_eps).
    smoothing : str
        One of ``FRICTION_SMOOTHINGS``.

    Returns
    -------
    array
        In [-1, 1], of v's shape.
    """
    u = v * (1.0 / eps)
    if smoothing == "tanh":
        return jnp.tanh(u)
    if smoothing == "algebraic":
        return u / divisor_sqrt(u * u + 1.0)  # a sqrt and divide on every CPU (u^2 + 1 >= 1)
    raise ValueError(f"friction smoothing must be one of {FRICTION_SMOOTHINGS}, got {smoothing!r}")


def full_forces(y: Array, p: ModelParams, i1, i2, smoothing: str = "tanh") -> tuple[Array, Array]:
    """full_forces(y, p, i1, i2, smoothing="tanh") -> (f1, f2) of eq. (7), rad/s^2.

    f_j = 2 Omega [zeta_j sgn(v_j) + alpha (v_j - v_k)] + Omega^2 [beta (phi_j - phi_k) - phi_j^3/6]
          - (i_j / J) M_mag(phi_j),   with (i/J) M_mag(phi) = 2 (a/(b J)) i phi exp(-phi^2/b).

    Parameters
    ----------
    y : array, shape (4, ...)
        (phi1, v1, phi2, v2), rad and rad/s.
    p : ModelParams
    i1, i2 : float or array
        Coil currents, A (positive repels).
    smoothing : str
        The smooth sign (``smooth_sgn``).

    Returns
    -------
    tuple of array, each of shape y.shape[1:]
    """
    phi1, v1, phi2, v2 = y[0], y[1], y[2], y[3]
    W, W2 = p.Omega, p.Omega * p.Omega
    dv = v1 - v2
    dphi = phi1 - phi2
    inv_b = 1.0 / p.b  # multiplications below, see smooth_sgn
    mag1 = 2.0 * p.kmag * i1 * phi1 * exp_nonpositive(-(phi1 * phi1) * inv_b)
    mag2 = 2.0 * p.kmag * i2 * phi2 * exp_nonpositive(-(phi2 * phi2) * inv_b)
    f1 = (
        2.0 * W * (p.zeta1 * smooth_sgn(v1, p.friction_eps, smoothing) + p.alpha * dv)
        + W2 * (p.beta * dphi - phi1 * phi1 * phi1 / 6.0)
        - mag1
    )
    f2 = (
        2.0 * W * (p.zeta2 * smooth_sgn(v2, p.friction_eps, smoothing) - p.alpha * dv)
        + W2 * (-p.beta * dphi - phi2 * phi2 * phi2 / 6.0)
        - mag2
    )
    return f1, f2


def full_rhs(t, y: Array, p: ModelParams, i1, i2, smoothing: str = "tanh") -> Array:
    """full_rhs(t, y, p, i1, i2, smoothing="tanh") -> dy/dt of eq. (6): dphi_j/dt = v_j,
    dv_j/dt = -Omega^2 phi_j - f_j.

    Parameters
    ----------
    t : float or array
        Time, s (unused: the field is autonomous; the currents carry any time dependence).
    y : array, shape (4, ...)
        (phi1, v1, phi2, v2), rad and rad/s.
    p : ModelParams
    i1, i2 : float or array
        Coil currents, A.
    smoothing : str
        The smooth sign of the friction (``smooth_sgn``).

    Returns
    -------
    array, shape y.shape
        rad/s and rad/s^2.
    """
    f1, f2 = full_forces(y, p, i1, i2, smoothing)
    W2 = p.Omega * p.Omega
    return jnp.stack([y[1], -W2 * y[0] - f1, y[3], -W2 * y[2] - f2])
