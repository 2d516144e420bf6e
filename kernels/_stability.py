"""Linearized system under constant currents: the quadratic potential (4), its eigenfrequencies
(5), the type of the equilibrium phi1 = phi2 = 0 over the (i1, i2) plane and the currents
where that type changes (Fig. 4)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ._params import ModelParams

__all__ = [
    "EQUILIBRIUM_NAMES",
    "MAXIMUM",
    "MINIMUM",
    "SADDLE",
    "classify_equilibrium",
    "critical_currents",
    "eigenfrequencies_squared",
    "hessian_eigenvalues",
    "quadratic_potential",
]

MINIMUM, SADDLE, MAXIMUM = 0, 1, 2
EQUILIBRIUM_NAMES = {MINIMUM: "minimum", SADDLE: "saddle", MAXIMUM: "maximum"}


def eigenfrequencies_squared(p: ModelParams, i1, i2) -> tuple[Array, Array]:
    """eigenfrequencies_squared(p, i1, i2) -> (omega_1^2, omega_2^2) of (5), omega_1^2 <=
    omega_2^2.

    omega^2 = (1 + beta) Omega^2 - k (i1 + i2) -/+ sqrt(beta^2 Omega^4 + k^2 (i1 - i2)^2),
    k = a/(b J), the eigenvalues of the Hessian of the quadratic potential (4).

    Parameters
    ----------
    p : ModelParams
    i1, i2 : float or array
        Constant currents, A.

    Returns
    -------
    tuple of array
        rad^2/s^2, of the broadcast shape of i1 and i2.
    """
    W2 = p.Omega * p.Omega
    mean = (1.0 + p.beta) * W2 - p.kmag * (i1 + i2)
    half = jnp.sqrt((p.beta * W2) ** 2 + (p.kmag * (i1 - i2)) ** 2)
    return mean - half, mean + half


def classify_equilibrium(p: ModelParams, i1, i2) -> Array:
    """classify_equilibrium(p, i1, i2) -> the type of the equilibrium phi1 = phi2 = 0 (Fig. 4).

    Returns
    -------
    array of int32
        MINIMUM (0: both omega^2 > 0), SADDLE (1: one negative) or MAXIMUM (2: both
        negative), of the broadcast shape of i1 and i2.
    """
    w1, w2 = eigenfrequencies_squared(p, i1, i2)
    return (w1 < 0).astype(jnp.int32) + (w2 < 0).astype(jnp.int32)


def quadratic_potential(phi1, phi2, p: ModelParams, i1, i2) -> Array:
    """quadratic_potential(phi1, phi2, p, i1, i2) -> V(phi1, phi2) of (4), rad^2/s^2.

    V = Omega^2 [phi1^2 + beta (phi1 - phi2)^2 + phi2^2] / 2 - k (i1 phi1^2 + i2 phi2^2),
    k = a/(b J): the undamped quadratic potential per unit inertia under constant currents;
    its Hessian has the eigenvalues (5).

    Parameters
    ----------
    phi1, phi2 : array
        Angles, rad.
    p : ModelParams
    i1, i2 : float or array
        Constant currents, A.

    Returns
    -------
    array
        Of the broadcast shape, rad^2/s^2.
    """
    W2 = p.Omega * p.Omega
    d = phi1 - phi2
    return 0.5 * W2 * (phi1 * phi1 + p.beta * d * d + phi2 * phi2) - p.kmag * (
        i1 * phi1 * phi1 + i2 * phi2 * phi2
    )


def critical_currents(p: ModelParams) -> dict[str, Array]:
    """critical_currents(p) -> where the boundaries of the Fig. 4 regions cross the diagonal
    and the axes of the (i1, i2) plane, A.

    With A = (1 + beta) Omega^2, B = beta Omega^2 and k = a/(b J), the Hessian of (4) is
    [[A - 2 k i1, -B], [-B, A - 2 k i2]]; a frequency (5) vanishes on
    (A - 2 k i1)(A - 2 k i2) = B^2, a hyperbola with asymptotes i1, i2 = A/(2k).

    Returns
    -------
    dict of str to array
        "diagonal_saddle": i1 = i2 = Omega^2/(2k), minimum -> saddle;
        "diagonal_maximum": i1 = i2 = (1 + 2 beta) Omega^2/(2k), saddle -> maximum;
        "one_coil": i1 with i2 = 0 (or i2 with i1 = 0) = (1 + 2 beta) Omega^2/(2k (1 + beta)),
        minimum -> saddle; "asymptote": A/(2k), the edge of the minimum region far from the
        diagonal.
    """
    W2 = p.Omega * p.Omega
    k2 = 2.0 * p.kmag
    return {
        "diagonal_saddle": W2 / k2,
        "diagonal_maximum": (1.0 + 2.0 * p.beta) * W2 / k2,
        "one_coil": (1.0 + 2.0 * p.beta) * W2 / (k2 * (1.0 + p.beta)),
        "asymptote": (1.0 + p.beta) * W2 / k2,
    }


def hessian_eigenvalues(p: ModelParams, i1, i2) -> Array:
    """hessian_eigenvalues(p, i1, i2) -> the eigenvalues of the Hessian of (4) at phi = 0,
    by automatic differentiation (an independent route to (5)), ascending, rad^2/s^2.

    Parameters
    ----------
    p : ModelParams
        Uniform (scalar) parameters.
    i1, i2 : array
        Currents, A, of one shape.

    Returns
    -------
    array, shape i1.shape + (2,)
    """
    import jax

    def hess(a, b):
        def V(x):
            return quadratic_potential(x[0], x[1], p, a, b)

        return jnp.linalg.eigvalsh(jax.hessian(V)(jnp.zeros(2)))

    a, b = jnp.broadcast_arrays(jnp.asarray(i1, float), jnp.asarray(i2, float))
    out = jax.vmap(hess)(a.ravel(), b.ravel())
    return out.reshape((*a.shape, 2))
