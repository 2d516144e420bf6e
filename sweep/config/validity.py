"""The model's validity at t = 0: no initial state of a sweep may swing beyond phi_max.

Both pendulums oscillate at about Omega = sqrt(mgs / J); the state (E, P, Delta) of (15)
gives pendulum j the angle amplitude sqrt(E (1 +- P)) / Omega (the paper's lambda_j =
E (1 +- P) / Omega^2 is its square), which the full model reaches within a quarter period
and the averaged forms hold as their envelope. ``model.phi_max`` bounds the cubic gravity
approximation of every model alike (status 2 beyond it), so an E0 above
(phi_max Omega)^2 / (1 + |P0|) starts outside the model and is refused.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

import kernels as K

from .grid import grid_values

#: the largest allowed E0 that an error states is rounded down to this many digits
_DIGITS = 6


def initial_amplitude(E0: float, P0: float, omega2: float) -> float:
    """initial_amplitude(E0, P0, omega2) -> the larger pendulum's angle amplitude (rad) of
    the state (E0, P0, any Delta0) on a rig of Omega^2 = omega2 (rad^2/s^2)."""
    return math.sqrt(E0) * math.sqrt(1.0 + abs(P0)) / math.sqrt(omega2)  # E0 near max: finite


def largest_E0(P0: float, omega2: float, phi_max: float) -> float:
    """largest_E0(P0, omega2, phi_max) -> the largest E0 (rad^2/s^2) of 6 significant digits
    whose initial amplitude at |P0| stays within phi_max (it passes the check as printed)."""
    exact = phi_max * phi_max * omega2 / (1.0 + abs(P0))
    if not exact > 0:
        return 0.0
    exp = math.floor(math.log10(exact)) - _DIGITS + 1
    mantissa = math.floor(exact / 10.0**exp)
    while mantissa > 0:
        value = float(f"{mantissa}e{exp}")
        if initial_amplitude(value, P0, omega2) <= phi_max:
            return value
        mantissa -= 1
    return 0.0


def _values(cfg: Any, name: str) -> tuple[str, np.ndarray] | None:
    """The values ``name`` (E0, P0) takes in cfg's sweep and the key that gives them: the
    grid's, else [simulate]'s (the grid's fallback); None if neither gives any."""
    entries = cfg.grid.entries()
    if name in entries:
        return f"grid.{name}", grid_values(name, entries[name])
    value = getattr(cfg.simulate, name, None)
    return None if value is None else (f"simulate.{name}", np.array([float(value)]))


def _rig_values(cfg: Any, name: str) -> np.ndarray:
    """The values of a rig parameter in cfg's sweep: the grid's, else [model.params]'s, else
    the preset's."""
    entries = cfg.grid.entries()
    if name in entries:
        return grid_values(name, entries[name])
    given = getattr(cfg.model.params, name)
    if given is None:
        given = getattr(K.PRESETS[cfg.model.magnets], name)
    return np.array([float(given)])


def check_initial_amplitude(cfg: Any) -> None:
    """ValueError naming the E0 key unless every initial state of cfg's sweep (the grid's
    E0 and P0, else [simulate]'s) swings within model.phi_max at t = 0, on every rig the
    grid sweeps (the smallest Omega: smallest mgs, largest J); the message states the
    largest allowed E0. The same bound holds for every model kind (full, averaged,
    multifidelity): it is the amplitude of the state, not of a model."""
    e0, p0 = _values(cfg, "E0"), _values(cfg, "P0")
    if e0 is None or p0 is None:
        return  # the grid is incomplete: grid_coords says so
    e_key, e_vals = e0
    p = float(np.max(np.abs(p0[1])))
    mgs, J = float(np.min(_rig_values(cfg, "mgs"))), float(np.max(_rig_values(cfg, "J")))
    omega2 = mgs / J
    phi_max = cfg.model.phi_max
    e = float(np.max(e_vals))
    amplitude = initial_amplitude(e, p, omega2) if omega2 > 0 else math.inf
    if amplitude <= phi_max:
        return
    raise ValueError(
        f"{e_key} = {e:g} is beyond the model's validity: at |P0| = {p:g} the initial angle "
        f"amplitude sqrt(E0 (1 + |P0|)) / Omega = {amplitude:.4g} rad exceeds model.phi_max = "
        f"{phi_max:g} rad; allowed: E0 <= {largest_E0(p, omega2, phi_max):g} rad2 s-2 "
        f"((phi_max Omega)^2 / (1 + |P0|), Omega = sqrt(mgs / J) = {math.sqrt(omega2):.4g} "
        f"rad/s with mgs = {mgs:g} N m, J = {J:g} kg m2)"
    )
