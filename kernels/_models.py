"""The integrable model forms, as data: vector field, observation, conversions, series.

``FULL``: (6)-(7), 4 states. ``ENVELOPE``: the averaged model in complex envelopes (regular
at P = +-1), 4 states. ``EPD``: the averaged model (17) in (E, P, Delta), 3 states, singular at
P = +-1. Each ``rhs`` is a pure function (t, y, params, i1, i2) -> dy/dt with the state on
axis 0 and any batch shape behind it. A model owns its conversions: its initial state from
(E, P, Delta) or from the angles (phi1, v1, phi2, v2), and the angles and phase shift of a
saved trajectory, so that callers never branch on which model they hold.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import jax.numpy as jnp
from jax import Array

from ._averaged import envelope_rhs, envelope_rhs_rows, epd_rhs, fast_phase_rate
from ._descriptors import (
    envelope_from_epd,
    envelope_from_state,
    epd_from_envelope,
    epq_from_envelope,
    epq_from_state,
    phase_shift,
    state_from_epd,
)
from ._full import full_rhs
from ._names import FRICTION_SMOOTHINGS

#: the pendulum angles and velocities every model reports in a time series
ANGLES = ("phi1", "v1", "phi2", "v2")


@dataclass(frozen=True)
class Model:
    """One model form; every function takes the state on axis 0 (any batch shape behind it).

    Parameters
    ----------
    name : str
        Registry key (``MODELS``), e.g. "full".
    state_names : tuple of str
        Names of the state rows (n_state of them).
    rhs : callable
        ``rhs(t, y, params, i1, i2) -> dy/dt``, shape of y.
    observe : callable
        ``observe(y, params) -> (E, P, Q)``: E in rad^2/s^2, P, Q unitless, eqs. (9), (13).
    amplitude : callable
        ``amplitude(y, params)``: the largest pendulum angle amplitude, rad (validity test).
    from_epd : callable, optional
        ``from_epd(E, P, Delta, params) -> y0``: the state of (E, P, Delta) at fast phase
        delta = 0, eq. (15); arrays broadcast, state stacked on axis 0.
    from_angles : callable, optional
        ``from_angles(x, params) -> y0``: the state of x = (phi1, v1, phi2, v2) (rad, rad/s)
        at t = 0.
    series : callable, optional
        ``series(t, y, params, i1, i2) -> dict``: phi1, v1, phi2, v2 and Delta (rad) along a
        saved trajectory y of shape (n_state, T) at times t (T,), with its currents (T,).
        The three conversions are what sweeps and ``sweep simulate`` need; a model without
        them (a test's linear model) can still be integrated, and calling a missing one
        raises NotImplementedError naming the model.
    singular : bool
        The form is singular at |P| = 1 (status 3 stops it there).
    rhs_rows : callable, optional
        The same field returning a tuple of rows: the integrator then steps a tuple of (B,)
        arrays, which keeps XLA from re-emitting shared subexpressions once per stacked row.
    """

    name: str
    state_names: tuple[str, ...]
    rhs: Callable
    observe: Callable
    amplitude: Callable
    from_epd: Callable | None = None
    from_angles: Callable | None = None
    series: Callable | None = None
    singular: bool = False
    rhs_rows: Callable | None = None

    def __post_init__(self):
        for field in ("from_epd", "from_angles", "series"):
            if getattr(self, field) is None:
                object.__setattr__(self, field, _missing(self.name, field))

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def reconstructs_angles(self) -> bool:
        """True when the angles of a time series are reconstructed, not the model's state."""
        return not set(ANGLES) <= set(self.state_names)


def _missing(name: str, field: str) -> Callable:
    def f(*args, **kwargs):
        raise NotImplementedError(f"model {name!r} has no {field} conversion")

    return f


def _angles(state, Delta) -> dict[str, Array]:
    return {**dict(zip(ANGLES, state, strict=True)), "Delta": Delta}


# -- full model (6)-(7) --------------------------------------------------------------------


def _full_amplitude(y, p):
    return jnp.maximum(jnp.abs(y[0]), jnp.abs(y[2]))


def _full_series(t, y, p, i1, i2):
    return _angles(y, phase_shift(y, p.Omega))


# -- averaged model in complex envelopes ---------------------------------------------------


def _envelope_amplitude(w, p):
    return jnp.sqrt(jnp.maximum(w[0] ** 2 + w[1] ** 2, w[2] ** 2 + w[3] ** 2)) / p.Omega


def _envelope_series(t, w, p, i1, i2):
    """z_j = w_j exp(-i Omega t): phi_j = Re z_j / Omega, v_j = Im z_j."""
    W = p.Omega
    rot = jnp.exp(-1j * W * t)
    z1 = (w[0] + 1j * w[1]) * rot
    z2 = (w[2] + 1j * w[3]) * rot
    state = jnp.stack([z1.real / W, z1.imag, z2.real / W, z2.imag])
    return _angles(state, phase_shift(state, W))


# -- averaged model (17) in (E, P, Delta) --------------------------------------------------


def _epd_observe(y, p):
    return y[0], y[1], jnp.cos(y[2])


def _epd_amplitude(y, p):
    return jnp.sqrt(jnp.maximum(y[0] * (1.0 + jnp.abs(y[1])), 0.0)) / p.Omega


def _epd_printed_rhs(t, y, p, i1, i2):
    return epd_rhs(t, y, p, i1, i2, printed=True)


def _epd_from_epd(E, P, Delta, p):
    return jnp.stack([E + 0 * P, P + 0 * E, Delta + 0 * E])


def _epd_from_angles(x, p):
    return jnp.stack(epd_from_envelope(envelope_from_state(x, p.Omega)))


def _epd_series(t, y, p, i1, i2):
    """The map (15) with the fast phase delta integrated from (18) by the trapezoid rule."""
    rate = fast_phase_rate(y, p, i1)
    steps = 0.5 * (rate[1:] + rate[:-1]) * jnp.diff(t)
    delta = jnp.concatenate([jnp.zeros(1, t.dtype), jnp.cumsum(steps)])
    state = state_from_epd(y[0], y[1], y[2], delta, p.Omega)
    return _angles(state, jnp.mod(y[2], 2.0 * jnp.pi))


FULL = Model(
    "full",
    ANGLES,
    full_rhs,
    lambda y, p: epq_from_state(y, p.Omega),
    _full_amplitude,
    from_epd=lambda E, P, Delta, p: state_from_epd(E, P, Delta, 0.0, p.Omega),
    from_angles=lambda x, p: x,
    series=_full_series,
)


def _full_rhs_algebraic(t, y, p, i1, i2):
    return full_rhs(t, y, p, i1, i2, smoothing="algebraic")


#: the full model with the algebraic smooth sign v / sqrt(v^2 + eps^2) (``full_model``)
FULL_ALGEBRAIC = replace(FULL, rhs=_full_rhs_algebraic)


def full_model(smoothing: str = "tanh") -> Model:
    """full_model(smoothing="tanh") -> the full model with that smooth sign of the friction.

    Parameters
    ----------
    smoothing : str
        "tanh" (``FULL``, the default) or "algebraic" (``FULL_ALGEBRAIC``); see
        ``kernels.smooth_sgn``.

    Returns
    -------
    Model

    Raises
    ------
    ValueError
        An unknown smoothing (naming the allowed ones).
    """
    if smoothing not in FRICTION_SMOOTHINGS:
        raise ValueError(
            f"friction smoothing must be one of {FRICTION_SMOOTHINGS}, got {smoothing!r}"
        )
    return FULL if smoothing == "tanh" else FULL_ALGEBRAIC


ENVELOPE = Model(
    "envelope",
    ("w1_re", "w1_im", "w2_re", "w2_im"),
    envelope_rhs,
    lambda w, p: epq_from_envelope(w),
    _envelope_amplitude,
    from_epd=lambda E, P, Delta, p: envelope_from_epd(E, P, Delta),
    from_angles=lambda x, p: envelope_from_state(x, p.Omega),
    series=_envelope_series,
    rhs_rows=envelope_rhs_rows,
)
EPD = Model(
    "epd",
    ("E", "P", "Delta"),
    epd_rhs,
    _epd_observe,
    _epd_amplitude,
    from_epd=_epd_from_epd,
    from_angles=_epd_from_angles,
    series=_epd_series,
    singular=True,
)
#: (17) exactly as printed (with the Omega^2/E^2 erratum); for tests and comparisons only.
EPD_PRINTED = replace(EPD, name="epd_printed", rhs=_epd_printed_rhs)

#: every model form by name
MODELS: dict[str, Model] = {m.name: m for m in (FULL, ENVELOPE, EPD, EPD_PRINTED)}
