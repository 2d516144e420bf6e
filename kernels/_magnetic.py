"""Magnetic potential and torque per unit current, (2)-(3), and their fast-phase average.

Positive current repels: the torque i * M(phi) pushes the pendulum away from phi = 0.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.scipy.special import i0e, i1e


def magnetic_potential(phi: Array, a: Array | float, b: Array | float) -> Array:
    """U_mag(phi) = a [1 - exp(-phi^2 / b)], eq. (2); N m rad / A."""
    return a * (1.0 - jnp.exp(-(phi * phi) / b))


def magnetic_torque(phi: Array, a: Array | float, b: Array | float) -> Array:
    """M_mag(phi) = dU_mag/dphi = (2 a / b) exp(-phi^2 / b) phi, eq. (3); N m / A."""
    return (2.0 * a / b) * jnp.exp(-(phi * phi) / b) * phi


def bessel_gain(z: Array) -> Array:
    """G(z) = e^-z [I0(z) - I1(z)], from the average of (3) over the fast phase (see docs).

    <cos(theta)^2 exp(-2 z cos(theta)^2)> = G(z) / 2; G(0) = 1, G(z) ~ 1/sqrt(2 pi) z^-3/2.
    """
    return i0e(z) - i1e(z)
