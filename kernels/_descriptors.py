"""Descriptive functions: energy matrix (9), E, P, Q (13), the phase shift Delta, the inverse
map (15), and the complex envelopes used by the regular averaged model.

E is the trace of the energy matrix (9) in rad^2/s^2 (the paper's "J"); P and Q are unitless.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ._xla_math import divisor_sqrt

__all__ = [
    "MODES",
    "EnergyMatrix",
    "energy_matrix",
    "envelope_from_epd",
    "envelope_from_state",
    "epd_from_envelope",
    "epq_from_energy_matrix",
    "epq_from_envelope",
    "epq_from_state",
    "mode_name",
    "phase_shift",
    "state_from_epd",
]


class EnergyMatrix(NamedTuple):
    """The energy matrix (9): its entries E11, E12, E22 in rad^2/s^2, arrays of one shape."""

    E11: Array
    E12: Array
    E22: Array


def energy_matrix(phi1, v1, phi2, v2, Omega) -> EnergyMatrix:
    """energy_matrix(phi1, v1, phi2, v2, Omega) -> EnergyMatrix, eq. (9).

    E_kj = (v_k v_j + Omega^2 phi_k phi_j) / 2.

    Parameters
    ----------
    phi1, v1, phi2, v2 : array
        Angles (rad) and angular velocities (rad/s), broadcastable to one shape.
    Omega : float or array
        Linear pendulum frequency, rad/s.

    Returns
    -------
    EnergyMatrix
        E11, E12, E22 in rad^2/s^2, of the broadcast shape.
    """
    W2 = Omega * Omega
    return EnergyMatrix(
        E11=0.5 * (v1 * v1 + W2 * phi1 * phi1),
        E12=0.5 * (v1 * v2 + W2 * phi1 * phi2),
        E22=0.5 * (v2 * v2 + W2 * phi2 * phi2),
    )


def epq_from_energy_matrix(m: EnergyMatrix) -> tuple[Array, Array, Array]:
    """epq_from_energy_matrix(m) -> (E, P, Q), eq. (13).

    E = E11 + E22, P = (E11 - E22)/E, Q = E12/sqrt(E11 E22). Q is clipped to [-1, 1] and finite
    for a pendulum at rest (E11 E22 is floored at the smallest normal number of its dtype).

    The floor is applied after the square root (``divisor_sqrt``: the same value, sqrt being
    monotonic), so that XLA compiles a correctly rounded sqrt and divide on every CPU instead
    of its rsqrt (scalar on AVX2, approximate on AVX-512).

    Parameters
    ----------
    m : EnergyMatrix

    Returns
    -------
    E : array
        Trace of the energy matrix, rad^2/s^2.
    P, Q : array
        Energy distribution and coherency index, unitless, of E's shape.
    """
    E = m.E11 + m.E22
    P = (m.E11 - m.E22) / E
    Q = m.E12 / divisor_sqrt(m.E11 * m.E22)
    return E, P, jnp.clip(Q, -1.0, 1.0)


def epq_from_state(y: Array, Omega) -> tuple[Array, Array, Array]:
    """epq_from_state(y, Omega) -> (E, P, Q) of full-model states, eqs. (9), (13).

    Parameters
    ----------
    y : array, shape (4, ...)
        (phi1, v1, phi2, v2) along axis 0, rad and rad/s.
    Omega : float or array
        rad/s.

    Returns
    -------
    tuple of array, each of shape y.shape[1:]
        E (rad^2/s^2), P, Q (unitless).
    """
    return epq_from_energy_matrix(energy_matrix(y[0], y[1], y[2], y[3], Omega))


def phase_shift(y: Array, Omega) -> Array:
    """phase_shift(y, Omega) -> Delta in [0, 2 pi): phase of pendulum 2 ahead of pendulum 1.

    With z_j = Omega phi_j + i v_j = A_j exp(-i theta_j) (see (15)), Delta = theta2 - theta1
    = arg(z1 conj(z2)), and cos Delta = Q; unlike arccos(Q) this resolves the sign of sin Delta.

    Parameters
    ----------
    y : array, shape (4, ...)
        (phi1, v1, phi2, v2), rad and rad/s.
    Omega : float or array
        rad/s.

    Returns
    -------
    array, shape y.shape[1:]
        Delta, rad.
    """
    z1 = Omega * y[0] + 1j * y[1]
    z2 = Omega * y[2] + 1j * y[3]
    return jnp.mod(jnp.angle(z1 * jnp.conj(z2)), 2.0 * jnp.pi)


def state_from_epd(E, P, Delta, delta, Omega) -> Array:
    """state_from_epd(E, P, Delta, delta, Omega) -> (phi1, v1, phi2, v2), inverse map (15).

    phi1 = sqrt(E(1+P)) cos(delta)/Omega, v1 = -sqrt(E(1+P)) sin(delta),
    phi2 = sqrt(E(1-P)) cos(delta+Delta)/Omega, v2 = -sqrt(E(1-P)) sin(delta+Delta).

    Parameters
    ----------
    E : array
        rad^2/s^2 (> 0).
    P : array
        Energy distribution in [-1, 1].
    Delta, delta : array or float
        Phase shift and fast phase, rad.
    Omega : float or array
        rad/s.

    Returns
    -------
    array, shape (4, *broadcast shape)
        The states stacked on axis 0 (rad, rad/s).
    """
    A1 = jnp.sqrt(E * (1.0 + P))
    A2 = jnp.sqrt(E * (1.0 - P))
    return jnp.stack(
        [
            A1 * jnp.cos(delta) / Omega,
            -A1 * jnp.sin(delta),
            A2 * jnp.cos(delta + Delta) / Omega,
            -A2 * jnp.sin(delta + Delta),
        ]
    )


def envelope_from_epd(E, P, Delta) -> Array:
    """envelope_from_epd(E, P, Delta) -> complex envelopes (Re w1, Im w1, Re w2, Im w2).

    w_j = A_j exp(-i psi_j) with A_j = sqrt(2 E_jj) (rad/s) and the slow phases psi1 = 0,
    psi2 = Delta, so that (15) with delta = Omega t + psi1 is recovered by
    z_j(t) = w_j exp(-i Omega t).

    Parameters
    ----------
    E : array
        rad^2/s^2.
    P : array
        Energy distribution in [-1, 1].
    Delta : array or float
        rad.

    Returns
    -------
    array, shape (4, *broadcast shape)
        Envelopes, rad/s.
    """
    A1 = jnp.sqrt(E * (1.0 + P))
    A2 = jnp.sqrt(E * (1.0 - P))
    zero = jnp.zeros_like(A1 * Delta)
    return jnp.stack([A1 + zero, zero, A2 * jnp.cos(Delta), -A2 * jnp.sin(Delta)])


def envelope_from_state(y: Array, Omega, t=0.0) -> Array:
    """envelope_from_state(y, Omega, t=0.0) -> envelopes of full states at time t.

    w_j = (Omega phi_j + i v_j) exp(i Omega t).

    Parameters
    ----------
    y : array, shape (4, ...)
        (phi1, v1, phi2, v2), rad and rad/s.
    Omega : float or array
        rad/s.
    t : float or array
        Time, s.

    Returns
    -------
    array, shape (4, ...)
        (Re w1, Im w1, Re w2, Im w2), rad/s.
    """
    rot = jnp.exp(1j * Omega * t)
    w1 = (Omega * y[0] + 1j * y[1]) * rot
    w2 = (Omega * y[2] + 1j * y[3]) * rot
    return jnp.stack([w1.real, w1.imag, w2.real, w2.imag])


def epq_from_envelope(w: Array) -> tuple[Array, Array, Array]:
    """epq_from_envelope(w) -> (E, P, Q) of envelopes, eq. (13).

    E_jj = |w_j|^2/2, E12 = Re(conj(w1) w2)/2 (the fast-phase average of (9)).

    Parameters
    ----------
    w : array, shape (4, ...)
        (Re w1, Im w1, Re w2, Im w2), rad/s.

    Returns
    -------
    tuple of array, each of shape w.shape[1:]
        E (rad^2/s^2), P, Q (unitless).
    """
    E11 = 0.5 * (w[0] * w[0] + w[1] * w[1])
    E22 = 0.5 * (w[2] * w[2] + w[3] * w[3])
    E12 = 0.5 * (w[0] * w[2] + w[1] * w[3])
    return epq_from_energy_matrix(EnergyMatrix(E11=E11, E12=E12, E22=E22))


def epd_from_envelope(w: Array) -> tuple[Array, Array, Array]:
    """epd_from_envelope(w) -> (E, P, Delta) of envelopes.

    Parameters
    ----------
    w : array, shape (4, ...)
        (Re w1, Im w1, Re w2, Im w2), rad/s.

    Returns
    -------
    tuple of array, each of shape w.shape[1:]
        E (rad^2/s^2), P (unitless) and Delta = psi2 - psi1 = arg(w1 conj(w2)) in
        [0, 2 pi), rad.
    """
    E, P, _ = epq_from_envelope(w)
    w1 = w[0] + 1j * w[1]
    w2 = w[2] + 1j * w[3]
    return E, P, jnp.mod(jnp.angle(w1 * jnp.conj(w2)), 2.0 * jnp.pi)


#: the synchronous modes by their coherency index Q = cos(Delta) (Section 4.2)
MODES = {"antiphase": -1.0, "elliptic": 0.0, "inphase": 1.0}


def mode_name(Q) -> str:
    """mode_name(Q) -> the synchronous mode nearest to the coherency index Q (13).

    Q = -1 antiphase, Q = 0 elliptic (Delta = pi/2; the 'rotating' mode of Fig. 13), Q = 1
    inphase; the boundaries are at Q = -1/2 and 1/2.

    Parameters
    ----------
    Q : float
        Unitless, in [-1, 1].

    Returns
    -------
    str
        "antiphase", "elliptic" or "inphase".
    """
    q = float(Q)
    return min(MODES, key=lambda k: abs(MODES[k] - q))
