"""Descriptive functions: energy matrix (9), E, P, Q (13), the phase shift Delta, the inverse
map (15), and the complex envelopes used by the regular averaged model.

E is the trace of the energy matrix (9) in rad^2/s^2 (the paper's "J"); P and Q are unitless.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class EnergyMatrix(NamedTuple):
    E11: Array
    E12: Array
    E22: Array


def energy_matrix(phi1, v1, phi2, v2, Omega) -> EnergyMatrix:
    """E_kj = (v_k v_j + Omega^2 phi_k phi_j) / 2, eq. (9); rad^2/s^2."""
    W2 = Omega * Omega
    return EnergyMatrix(
        E11=0.5 * (v1 * v1 + W2 * phi1 * phi1),
        E12=0.5 * (v1 * v2 + W2 * phi1 * phi2),
        E22=0.5 * (v2 * v2 + W2 * phi2 * phi2),
    )


def epq_from_energy_matrix(m: EnergyMatrix) -> tuple[Array, Array, Array]:
    """(E, P, Q) of eq. (13): E = E11 + E22, P = (E11 - E22)/E, Q = E12/sqrt(E11 E22).

    Q is clipped to [-1, 1] and finite for a pendulum at rest (E11 E22 is floored at the
    smallest normal number of its dtype).
    """
    E = m.E11 + m.E22
    P = (m.E11 - m.E22) / E
    prod = m.E11 * m.E22
    Q = m.E12 / jnp.sqrt(jnp.maximum(prod, jnp.finfo(jnp.result_type(prod)).tiny))
    return E, P, jnp.clip(Q, -1.0, 1.0)


def epq_from_state(y: Array, Omega) -> tuple[Array, Array, Array]:
    """(E, P, Q) of a full-model state y = (phi1, v1, phi2, v2) along axis 0, eqs. (9), (13)."""
    return epq_from_energy_matrix(energy_matrix(y[0], y[1], y[2], y[3], Omega))


def phase_shift(y: Array, Omega) -> Array:
    """Delta in [0, 2 pi): phase of pendulum 2 ahead of pendulum 1 (rad), with cos Delta = Q.

    With z_j = Omega phi_j + i v_j = A_j exp(-i theta_j) (see (15)), Delta = theta2 - theta1
    = arg(z1 conj(z2)); unlike arccos(Q) this resolves the sign of sin Delta.
    """
    z1 = Omega * y[0] + 1j * y[1]
    z2 = Omega * y[2] + 1j * y[3]
    return jnp.mod(jnp.angle(z1 * jnp.conj(z2)), 2.0 * jnp.pi)


def state_from_epd(E, P, Delta, delta, Omega) -> Array:
    """Inverse map (15): (E, P, Delta, delta) -> (phi1, v1, phi2, v2), stacked on axis 0.

    phi1 = sqrt(E(1+P)) cos(delta)/Omega, v1 = -sqrt(E(1+P)) sin(delta),
    phi2 = sqrt(E(1-P)) cos(delta+Delta)/Omega, v2 = -sqrt(E(1-P)) sin(delta+Delta).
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
    """Complex envelopes w_j = A_j exp(-i psi_j) as 4 reals (Re w1, Im w1, Re w2, Im w2).

    A_j = sqrt(2 E_jj) (rad/s) and the slow phases psi1 = 0, psi2 = Delta, so that (15) with
    delta = Omega t + psi1 is recovered by z_j(t) = w_j exp(-i Omega t).
    """
    A1 = jnp.sqrt(E * (1.0 + P))
    A2 = jnp.sqrt(E * (1.0 - P))
    zero = jnp.zeros_like(A1 * Delta)
    return jnp.stack([A1 + zero, zero, A2 * jnp.cos(Delta), -A2 * jnp.sin(Delta)])


def envelope_from_state(y: Array, Omega, t=0.0) -> Array:
    """Envelope of a full state at time t: w_j = (Omega phi_j + i v_j) exp(i Omega t)."""
    rot = jnp.exp(1j * Omega * t)
    w1 = (Omega * y[0] + 1j * y[1]) * rot
    w2 = (Omega * y[2] + 1j * y[3]) * rot
    return jnp.stack([w1.real, w1.imag, w2.real, w2.imag])


def epq_from_envelope(w: Array) -> tuple[Array, Array, Array]:
    """(E, P, Q) of envelopes: E_jj = |w_j|^2/2, E12 = Re(conj(w1) w2)/2, eq. (13)."""
    E11 = 0.5 * (w[0] * w[0] + w[1] * w[1])
    E22 = 0.5 * (w[2] * w[2] + w[3] * w[3])
    E12 = 0.5 * (w[0] * w[2] + w[1] * w[3])
    return epq_from_energy_matrix(EnergyMatrix(E11=E11, E12=E12, E22=E22))


def epd_from_envelope(w: Array) -> tuple[Array, Array, Array]:
    """(E, P, Delta) of envelopes, Delta = psi2 - psi1 = arg(w1 conj(w2)) in [0, 2 pi)."""
    E, P, _ = epq_from_envelope(w)
    w1 = w[0] + 1j * w[1]
    w2 = w[2] + 1j * w[3]
    return E, P, jnp.mod(jnp.angle(w1 * jnp.conj(w2)), 2.0 * jnp.pi)
