"""Rig parameters: the derived quantities (8) of the Table 2 presets (kernels._rig).

Units follow the paper: angles in rad, time in s, torques in N m, currents in A.
The derived ``zeta1``, ``zeta2`` and ``alpha`` are called unitless in the paper; by (8) they
carry 1/s (c/(J Omega) with c in N m is rad/s^2 over rad/s): we keep the paper's values and
state that unit honestly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ._rig import RigParams  # Table 2 and the record live there, JAX-free

__all__ = ["ModelParams", "model_params"]

ArrayLike = Array | float


class ModelParams(NamedTuple):
    """What the vector fields need: the derived parameters (8) plus the magnetic and friction
    constants. Every field is a float or an array broadcastable to the batch.

    Parameters
    ----------
    Omega : float or array
        Linear pendulum frequency sqrt(mgs/J), rad/s.
    beta : float or array
        ke/mgs, unitless.
    zeta1, zeta2 : float or array
        c_j/(2 J Omega), 1/s.
    alpha : float or array
        ce/(2 J Omega), unitless.
    kmag : float or array
        a/(b J), 1/(s^2 A): the magnetic stiffness per unit current of (4).
    b : float or array
        Width of the magnetic potential, rad^2.
    friction_eps : float or array
        Width of the smooth sgn, rad/s.
    R : float or array
        Coil resistance, ohm.
    """

    Omega: ArrayLike
    beta: ArrayLike
    zeta1: ArrayLike
    zeta2: ArrayLike
    alpha: ArrayLike
    kmag: ArrayLike
    b: ArrayLike
    friction_eps: ArrayLike
    R: ArrayLike


def model_params(rig: RigParams, friction_eps: ArrayLike = 1e-3) -> ModelParams:
    """model_params(rig, friction_eps=1e-3) -> ModelParams: the derived parameters (8).

    Omega = sqrt(mgs/J), beta = ke/mgs, zeta_j = c_j/(2 J Omega), alpha = ce/(2 J Omega).

    Parameters
    ----------
    rig : RigParams
        Table 2 values (floats or arrays broadcastable to the batch).
    friction_eps : float or array
        Width of the smooth sgn, rad/s.

    Returns
    -------
    ModelParams
        JAX arrays of the broadcast shape of the fields they derive from.
    """
    Omega = jnp.sqrt(jnp.asarray(rig.mgs) / rig.J)
    two_J_Omega = 2.0 * rig.J * Omega
    return ModelParams(
        Omega=Omega,
        beta=jnp.asarray(rig.ke) / rig.mgs,
        zeta1=rig.c1 / two_J_Omega,
        zeta2=rig.c2 / two_J_Omega,
        alpha=rig.ce / two_J_Omega,
        kmag=jnp.asarray(rig.a) / (rig.b * rig.J),
        b=jnp.asarray(rig.b),
        friction_eps=jnp.asarray(friction_eps),
        R=jnp.asarray(rig.R),
    )
