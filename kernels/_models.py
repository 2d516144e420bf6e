"""The three integrable forms, as data: vector field, observation (E, P, Q), amplitude.

``FULL``: (6)-(7), 4 states. ``ENVELOPE``: the averaged model in complex envelopes (regular
at P = +-1), 4 states. ``EPD``: the averaged model (17) in (E, P, Delta), 3 states, singular at
P = +-1. Each ``rhs`` is a pure function (t, y, params, i1, i2) -> dy/dt with the state on
axis 0 and any batch shape behind it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp

from ._averaged import envelope_rhs, envelope_rhs_rows, epd_rhs
from ._descriptors import epq_from_envelope, epq_from_state
from ._full import full_rhs


@dataclass(frozen=True)
class Model:
    """One model form. ``amplitude(y, p)`` is the largest pendulum angle amplitude (rad)."""

    name: str
    state_names: tuple[str, ...]
    rhs: Callable
    observe: Callable
    amplitude: Callable
    singular: bool = False
    #: same field returning a tuple of rows: the integrator then steps a tuple of (B,) arrays,
    #: which keeps XLA from re-emitting shared subexpressions once per stacked row
    rhs_rows: Callable | None = None

    @property
    def n_state(self) -> int:
        return len(self.state_names)


def _full_amplitude(y, p):
    return jnp.maximum(jnp.abs(y[0]), jnp.abs(y[2]))


def _envelope_amplitude(w, p):
    return jnp.sqrt(jnp.maximum(w[0] ** 2 + w[1] ** 2, w[2] ** 2 + w[3] ** 2)) / p.Omega


def _epd_observe(y, p):
    return y[0], y[1], jnp.cos(y[2])


def _epd_amplitude(y, p):
    return jnp.sqrt(jnp.maximum(y[0] * (1.0 + jnp.abs(y[1])), 0.0)) / p.Omega


def _epd_printed_rhs(t, y, p, i1, i2):
    return epd_rhs(t, y, p, i1, i2, printed=True)


FULL = Model(
    "full",
    ("phi1", "v1", "phi2", "v2"),
    full_rhs,
    lambda y, p: epq_from_state(y, p.Omega),
    _full_amplitude,
)
ENVELOPE = Model(
    "envelope",
    ("w1_re", "w1_im", "w2_re", "w2_im"),
    envelope_rhs,
    lambda w, p: epq_from_envelope(w),
    _envelope_amplitude,
    rhs_rows=envelope_rhs_rows,
)
EPD = Model("epd", ("E", "P", "Delta"), epd_rhs, _epd_observe, _epd_amplitude, singular=True)
#: (17) exactly as printed (with the Omega^2/E^2 erratum); for tests and comparisons only.
EPD_PRINTED = Model(
    "epd_printed",
    ("E", "P", "Delta"),
    _epd_printed_rhs,
    _epd_observe,
    _epd_amplitude,
    singular=True,
)

MODELS: dict[str, Model] = {m.name: m for m in (FULL, ENVELOPE, EPD, EPD_PRINTED)}
