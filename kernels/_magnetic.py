"""Magnetic potential and torque per unit current, (2)-(3), and their fast-phase average.

Positive current repels: the torque i * M(phi) pushes the pendulum away from phi = 0.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.scipy.special import i0e, i1e

from ._xla_math import exp_nonpositive

__all__ = ["bessel_gain", "bessel_gain_reference", "magnetic_potential", "magnetic_torque"]


def magnetic_potential(phi: Array, a: Array | float, b: Array | float) -> Array:
    """magnetic_potential(phi, a, b) -> U_mag(phi) = a [1 - exp(-phi^2 / b)], eq. (2).

    Parameters
    ----------
    phi : array
        Angle, rad.
    a : float or array
        Strength, N m rad / A.
    b : float or array
        Width, rad^2.

    Returns
    -------
    array
        Potential per unit current, N m rad / A, of phi's shape.
    """
    return a * (1.0 - exp_nonpositive(-(phi * phi) / b))


def magnetic_torque(phi: Array, a: Array | float, b: Array | float) -> Array:
    """magnetic_torque(phi, a, b) -> M_mag(phi) = dU_mag/dphi = (2 a / b) exp(-phi^2 / b) phi,
    eq. (3).

    Parameters
    ----------
    phi : array
        Angle, rad.
    a, b : float or array
        As for ``magnetic_potential``.

    Returns
    -------
    array
        Torque per unit current, N m / A (positive current repels).
    """
    return (2.0 * a / b) * exp_nonpositive(-(phi * phi) / b) * phi


def bessel_gain_reference(z: Array) -> Array:
    """bessel_gain_reference(z) -> G(z) = e^-z [I0(z) - I1(z)] from jax.scipy.special.

    The fast-phase average of the torque (3): <cos(theta)^2 exp(-2 z cos(theta)^2)> = G(z)/2;
    G(0) = 1 and G(z) ~ (2 pi z)^-1/2 / (2 z) for large z.

    Parameters
    ----------
    z : array
        Unitless, >= 0.

    Returns
    -------
    array
        G(z), unitless, of z's shape.
    """
    return i0e(z) - i1e(z)


# G(z) (1 + z)^1.5 as a polynomial of degree 32 in u = (z - 8)/(z + 8) in [-1, 1), which maps
# all of z >= 0: a Chebyshev least-squares fit on 12000 Chebyshev nodes (reference:
# scipy.special i0e - i1e for z <= 64, the asymptotic series of e^-z I_nu(z) to 1/z^8 beyond),
# converted to monomials (all |coefficients| < 1.3, so Horner's rule is well conditioned).
# Its relative error bound on 0 <= z <= 1e8 is asserted by
# tests/kernels/test_params_descriptors.py::test_fast_bessel_gain_error_bound. Horner's single-use
# chain keeps XLA from re-emitting shared subexpressions (a Clenshaw form of the same
# polynomial re-emits them in the loop: benchmarks/RESULTS.md L27).
_HORNER = (
    0.2508107912317299,
    -0.11342190498901464,
    0.13942780166874097,
    -0.17883535493933356,
    0.24307167896797843,
    -0.34023972577937006,
    0.4359610800812903,
    -0.3908892162904628,
    -0.002445787980809855,
    0.7085019054274675,
    -1.0921986197056335,
    0.3776384593904578,
    0.9543096140699543,
    -1.0544133364379422,
    -0.5082385610947223,
    1.2037753858645481,
    0.338932178186797,
    -1.1969162156712736,
    -0.37939090955937405,
    1.0909014207040824,
    0.4926726301287663,
    -0.8740513666968699,
    -0.5342593950970648,
    0.5748244919830476,
    0.4412964858229643,
    -0.28963748391950267,
    -0.26500666983325544,
    0.10280490794749497,
    0.10912833615776002,
    -0.02256633371088289,
    -0.027571517084131802,
    0.002259937218362659,
    0.0032364341395792772,
)


def bessel_gain(z: Array) -> Array:
    """bessel_gain(z) -> G(z) = e^-z [I0(z) - I1(z)] for z >= 0, fast.

    One polynomial in (z - 8)/(z + 8) (Horner) over (1 + z)^1.5; relative error below 1e-11
    (tested against scipy).

    Parameters
    ----------
    z : array
        Unitless (negative values are taken as 0).

    Returns
    -------
    array
        G(z), of z's shape and dtype.
    """
    z = jnp.maximum(z, 0.0)
    u = (z - 8.0) / (z + 8.0)
    acc = jnp.full_like(u, _HORNER[-1])
    for c in _HORNER[-2::-1]:
        acc = acc * u + c
    zp1 = 1.0 + z
    return acc / (zp1 * jnp.sqrt(zp1))
