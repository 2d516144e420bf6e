"""Leading-order averaged models: (17)-(18) in (E, P, Delta), the same averaging written in
complex envelopes (regular through localization), and the linearizations (20)-(21).

Every term is derived in docs/averaging.md. In short: with z_j = Omega phi_j + i v_j and the
envelope w_j = z_j exp(i Omega t) = A_j exp(-i psi_j), (6) gives exactly
dw_j/dt = -i f_j exp(i Omega t); averaging over the fast phase (16) gives

  dw_j/dt = -(4 Omega zeta_j / pi) w_j/|w_j|                 (dry friction)
            - (Omega alpha + i Omega beta / 2) (w_j - w_k)   (spring damping, coupling)
            + i |w_j|^2 w_j / (16 Omega)                     (cubic gravity term)
            + i (kmag i_j / Omega) G(z_j) w_j,               (magnetic torque (3))

z_j = |w_j|^2 / (2 b Omega^2) = lambda_j / (2 b), G(z) = e^-z [I0(z) - I1(z)], kmag = a/(b J).
E = (|w1|^2 + |w2|^2)/2, P = (|w1|^2 - |w2|^2)/(2E), Delta = psi2 - psi1.

Erratum of (17): the friction term of dP/dt is (4/pi)(Omega^4/E^2)(...), not Omega^2/E^2
(zeta is in 1/s, lambda in rad^2, E in rad^2/s^2: only Omega^4 gives 1/s). The printed form is
kept as ``epd_rhs_printed`` (the ``EPD_PRINTED`` model) so that tests can show the difference.
Erratum of (20)-(21): the Bessel functions are I0 and I1 (not "n = 1, 2") at E/(2 b Omega^2);
the undefined nu of the sentence after (21) is alpha; and the magnetic (i1 + i2) term of the
P coefficient in (21) has the opposite sign to (20) (it comes from dDelta/dt exactly like the
E/8 term, whose sign (21) does flip).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ._magnetic import bessel_gain
from ._params import ModelParams
from ._xla_math import divisor_sqrt

__all__ = [
    "LinearCoefficients",
    "envelope_rhs",
    "epd_rhs",
    "epd_rhs_printed",
    "fast_phase_rate",
    "inphase_damping_threshold",
    "linearized_coefficients",
    "linearized_rhs",
    "linearized_trajectory",
]

_FOUR_OVER_PI = 4.0 / jnp.pi


def epd_rhs(t, y: Array, p: ModelParams, i1, i2, *, gain=bessel_gain) -> Array:
    """epd_rhs(t, y, p, i1, i2) -> d(E, P, Delta)/dt of the averaged model (17), corrected
    (see module docstring).

    lambda_1 = E (1 + P)/Omega^2, lambda_2 = E (1 - P)/Omega^2 (rad^2). Singular at P = +-1
    (sqrt(1 - P^2) -> 0).

    Parameters
    ----------
    t : float or array
        s (unused).
    y : array, shape (3, ...)
        E (rad^2/s^2), P (unitless), Delta (rad).
    p : ModelParams
    i1, i2 : float or array
        Coil currents, A.
    gain : callable
        G(z) = e^-z [I0(z) - I1(z)] (default the fast ``bessel_gain``).

    Returns
    -------
    array, shape y.shape
        rad^2/s^3, 1/s, rad/s.
    """
    return _epd_rhs(y, p, (i1, i2), gain, printed=False)


def epd_rhs_printed(t, y: Array, p: ModelParams, i1, i2, *, gain=bessel_gain) -> Array:
    """epd_rhs_printed(t, y, p, i1, i2) -> (17) as printed: ``epd_rhs`` with the printed
    Omega^2/E^2 factor of the friction term of dP/dt (the erratum), for the tests that show
    the difference."""
    return _epd_rhs(y, p, (i1, i2), gain, printed=True)


def _epd_rhs(y: Array, p: ModelParams, currents, gain, printed: bool) -> Array:
    E, P, Delta = y[0], y[1], y[2]
    i1, i2 = currents
    W = p.Omega
    W2 = W * W
    lam1 = E * (1.0 + P) / W2
    lam2 = E * (1.0 - P) / W2
    r1 = jnp.sqrt(jnp.maximum(lam1, 0.0))
    r2 = jnp.sqrt(jnp.maximum(lam2, 0.0))
    s = jnp.sqrt(jnp.maximum(1.0 - P * P, 0.0))
    cD, sD = jnp.cos(Delta), jnp.sin(Delta)
    dE = -2.0 * p.alpha * W * E * (1.0 - s * cD) - _FOUR_OVER_PI * W2 * (
        p.zeta1 * r1 + p.zeta2 * r2
    )
    fric_factor = W2 / (E * E) if printed else W2 * W2 / (E * E)
    dP = W * s * (p.beta * sD - 2.0 * p.alpha * P * cD) - _FOUR_OVER_PI * fric_factor * (
        p.zeta1 * lam2 * r1 - p.zeta2 * lam1 * r2
    )
    G1 = gain(lam1 / (2.0 * p.b))
    G2 = gain(lam2 / (2.0 * p.b))
    dDelta = (
        E * P * (1.0 / (8.0 * W))  # a product: see envelope_rhs_rows
        - (W / s) * (p.beta * P * cD + 2.0 * p.alpha * sD)
        + (p.kmag / W) * (i1 * G1 - i2 * G2)
    )
    return jnp.stack([dE, dP, dDelta])


def fast_phase_rate(y: Array, p: ModelParams, i1, *, gain=bessel_gain) -> Array:
    """fast_phase_rate(y, p, i1) -> d delta/dt of (18): the carrier frequency of pendulum 1.

    Parameters
    ----------
    y : array, shape (3, ...)
        E (rad^2/s^2), P, Delta (rad).
    p : ModelParams
    i1 : float or array
        Current of coil 1, A.

    Returns
    -------
    array, shape y.shape[1:]
        rad/s.
    """
    E, P, Delta = y[0], y[1], y[2]
    W = p.Omega
    lam1 = E * (1.0 + P) / (W * W)
    lam2 = E * (1.0 - P) / (W * W)
    ratio = jnp.sqrt(lam2 / lam1)
    return W * (
        1.0
        + 0.5 * p.beta
        - lam1 / 16.0
        - 0.5 * ratio * (p.beta * jnp.cos(Delta) - 2.0 * p.alpha * jnp.sin(Delta))
    ) - (p.kmag / W) * i1 * gain(lam1 / (2.0 * p.b))


def envelope_rhs(t, w: Array, p: ModelParams, i1, i2, *, gain=bessel_gain) -> Array:
    """envelope_rhs(t, w, p, i1, i2) -> dw/dt of the averaged model in complex envelopes.

    Parameters
    ----------
    t : float or array
        s (unused).
    w : array, shape (4, ...)
        (Re w1, Im w1, Re w2, Im w2), rad/s.
    p : ModelParams
    i1, i2 : float or array
        Coil currents, A.

    Returns
    -------
    array, shape w.shape
        rad/s^2, the rows of ``envelope_rhs_rows`` stacked on axis 0.
    """
    return jnp.stack(envelope_rhs_rows(t, w, p, i1, i2, gain=gain))


def envelope_rhs_rows(t, w, p: ModelParams, i1, i2, *, gain=bessel_gain) -> tuple:
    """dw/dt of the averaged model in complex envelopes (module docstring), as 4 real rows.

    w = (Re w1, Im w1, Re w2, Im w2) in rad/s. The dry-friction direction w/|w| is smoothed to
    w/sqrt(|w|^2 + friction_eps^2), the average of the smooth sgn for |w| >> friction_eps.
    """
    x1, y1, x2, y2 = w[0], w[1], w[2], w[3]
    W = p.Omega
    eps2 = p.friction_eps * p.friction_eps
    n1 = x1 * x1 + y1 * y1
    n2 = x2 * x2 + y2 * y2
    g1 = _FOUR_OVER_PI * W * p.zeta1 / divisor_sqrt(n1 + eps2)  # sqrt (n + eps^2 > tiny)
    g2 = _FOUR_OVER_PI * W * p.zeta2 / divisor_sqrt(n2 + eps2)
    inv_2bW2 = 1.0 / (2.0 * p.b * W * W)
    # x * (1/c), not x / c: XLA rewrites a division by a uniform (0-d) c into this product
    # but divides lane by lane when c is per lane; written out, a rig that is per lane
    # (sampled, swept) computes bit for bit what the same uniform rig computes
    inv_16W = 1.0 / (16.0 * W)
    om1 = n1 * inv_16W + (p.kmag / W) * i1 * gain(n1 * inv_2bW2)
    om2 = n2 * inv_16W + (p.kmag / W) * i2 * gain(n2 * inv_2bW2)
    ka = W * p.alpha
    kb = 0.5 * W * p.beta
    dx, dy = x1 - x2, y1 - y2
    return (
        -g1 * x1 - om1 * y1 - ka * dx + kb * dy,
        -g1 * y1 + om1 * x1 - ka * dy - kb * dx,
        -g2 * x2 - om2 * y2 + ka * dx - kb * dy,
        -g2 * y2 + om2 * x2 + ka * dy + kb * dx,
    )


class LinearCoefficients(NamedTuple):
    """Coefficients of P'' + damping P' + stiffness P = forcing (E and currents frozen):
    damping in 1/s, stiffness in 1/s^2, forcing in 1/s^2."""

    damping: Array
    stiffness: Array
    forcing: Array


def linearized_coefficients(E, p: ModelParams, i1, i2, mode: str) -> LinearCoefficients:
    """linearized_coefficients(E, p, i1, i2, mode) -> LinearCoefficients of (20)
    (mode="antiphase", Delta near pi) or (21) (mode="inphase").

    (20): P'' - 2 Omega (2 alpha + Z) P' + {Omega^2 [beta^2 + 4 alpha (alpha + Z)] + beta E/8
          + K (i1 + i2)} P = F - (a beta/(J b)) G0 (i1 - i2)
    (21): P'' + 2 Omega (2 alpha - Z) P' + {Omega^2 [beta^2 + 4 alpha (alpha - Z)] - beta E/8
          - K (i1 + i2)} P = -F + (a beta/(J b)) G0 (i1 - i2)
    with F = 8 alpha Omega^2 (zeta1 - zeta2)/(pi sqrt E),
    Z = (zeta1 + zeta2)/(pi sqrt E), z = E/(2 b Omega^2), G0 = e^-z (I0 - I1) and
    K = (a beta/(J b^2 Omega^2)) e^-z [(b Omega^2 + E) I1 - E I0] (sign of K in (21) corrected).

    Parameters
    ----------
    E : float or array
        Frozen energy, rad^2/s^2.
    p : ModelParams
    i1, i2 : float or array
        Constant currents, A.
    mode : {"antiphase", "inphase"}

    Returns
    -------
    LinearCoefficients

    Raises
    ------
    ValueError
        Another mode.
    """
    from jax.scipy.special import i0e, i1e

    W = p.Omega
    W2 = W * W
    sqE = jnp.sqrt(E)
    Z = (p.zeta1 + p.zeta2) / (jnp.pi * sqE)
    z = E / (2.0 * p.b * W2)
    e_i0, e_i1 = i0e(z), i1e(z)
    G0 = e_i0 - e_i1
    # a beta / (J b) = kmag beta; a beta / (J b^2 Omega^2) = kmag beta / (b Omega^2)
    K = p.kmag * p.beta / (p.b * W2) * ((p.b * W2 + E) * e_i1 - E * e_i0)
    fric = 8.0 * p.alpha * W2 * (p.zeta1 - p.zeta2) / (jnp.pi * sqE)
    mag = p.kmag * p.beta * G0 * (i1 - i2)
    if mode == "antiphase":
        return LinearCoefficients(
            damping=-2.0 * W * (2.0 * p.alpha + Z),
            stiffness=W2 * (p.beta**2 + 4.0 * p.alpha * (p.alpha + Z))
            + p.beta * E / 8.0
            + K * (i1 + i2),
            forcing=fric - mag,
        )
    if mode == "inphase":
        return LinearCoefficients(
            damping=2.0 * W * (2.0 * p.alpha - Z),
            stiffness=W2 * (p.beta**2 + 4.0 * p.alpha * (p.alpha - Z))
            - p.beta * E / 8.0
            - K * (i1 + i2),
            forcing=-fric + mag,
        )
    raise ValueError(f"mode must be 'antiphase' or 'inphase', got {mode!r}")


def linearized_rhs(t, y: Array, c: LinearCoefficients) -> Array:
    """linearized_rhs(t, y, c) -> d(P, dP/dt)/dt of (20) or (21):
    P'' = forcing - damping P' - stiffness P.

    Parameters
    ----------
    t : float or array
        s (unused).
    y : array, shape (2, ...)
        P (unitless) and dP/dt (1/s).
    c : LinearCoefficients
        ``linearized_coefficients(E, p, i1, i2, mode)``.

    Returns
    -------
    array, shape y.shape
        1/s, 1/s^2.
    """
    P, dP = y[0], y[1]
    return jnp.stack([dP, c.forcing - c.damping * dP - c.stiffness * P])


def inphase_damping_threshold(p: ModelParams) -> Array:
    """inphase_damping_threshold(p) -> sqrt(E) above which the damping of (21) is positive.

    Returns
    -------
    array
        (zeta1 + zeta2)/(2 alpha pi), rad/s.
    """
    return (p.zeta1 + p.zeta2) / (2.0 * p.alpha * jnp.pi)


def linearized_trajectory(t, E, currents, p: ModelParams, mode: str, start) -> Array:
    """linearized_trajectory(t, E, (i1, i2), p, mode, (P0, dP0)) -> P(t) of (20) or (21)
    (RK4).

    The slow excitation E and the currents are given along the time grid (for example E(t)
    of a (17) solution and the currents of the law), so that (20)-(21) are integrated with
    E varying as the paper assumes ("E decays slowly"); values between grid points are
    interpolated linearly.

    Parameters
    ----------
    t : array, shape (T,)
        Uniform times, s.
    E : array, shape (T,)
        rad^2/s^2.
    currents : tuple of two arrays, shape (T,)
        Coil currents i1, i2, A.
    p : ModelParams
    mode : {"antiphase", "inphase"}
    start : tuple of float
        P(t[0]) and dP/dt(t[0]) (1/s; the paper takes it from the second row of (17)).

    Returns
    -------
    array, shape (T,)
        P, unitless.
    """
    import jax

    t, E, i1, i2 = (jnp.asarray(a) for a in (t, E, *currents))
    P0, dP0 = start
    h = t[1] - t[0]

    def rhs(y, e, a, b):
        return linearized_rhs(0.0, y, linearized_coefficients(e, p, a, b, mode))

    def step(y, k):
        e0, e1 = E[k], E[k + 1]
        a0, a1 = i1[k], i1[k + 1]
        b0, b1 = i2[k], i2[k + 1]
        em, am, bm = 0.5 * (e0 + e1), 0.5 * (a0 + a1), 0.5 * (b0 + b1)
        k1 = rhs(y, e0, a0, b0)
        k2 = rhs(y + 0.5 * h * k1, em, am, bm)
        k3 = rhs(y + 0.5 * h * k2, em, am, bm)
        k4 = rhs(y + h * k3, e1, a1, b1)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y, y[0]

    y0 = jnp.stack([jnp.asarray(P0, E.dtype), jnp.asarray(dP0, E.dtype)])
    _, P = jax.lax.scan(step, y0, jnp.arange(t.shape[0] - 1))
    return jnp.concatenate([y0[:1], P])
