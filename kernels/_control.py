"""Control laws: coil currents (A) as functions of time and the observed (E, P, Q).

none: i1 = i2 = 0.   open_loop (19): c(t) = A + B sin^2(pi t / tk), coils "opposite"
(i2 = -i1 = -c) or "first" (i1 = c, i2 = 0).   feedback (22): i1 = -i0 Q, i2 = +i0 Q.
feedback_decay (24): (22) times (1 - exp(-eta E)).   target = 1 mirrors any law (i1 <-> i2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp

LAWS = ("none", "open_loop", "feedback", "feedback_decay")
COILS = ("opposite", "first")


class Gains(NamedTuple):
    """Control gains; floats or batch arrays. i0, A, B in A; eta in s^2/rad^2; tk in s."""

    i0: object = 0.0
    eta: object = 0.0
    A: object = 0.0
    B: object = 0.0
    tk: object = 1.0


@dataclass(frozen=True)
class Controller:
    """A control law with its static choices (law, coils, target); hashable for jit."""

    law: str = "feedback"
    coils: str = "opposite"
    target: int = 2

    def __post_init__(self):
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if self.coils not in COILS:
            raise ValueError(f"coils must be one of {COILS}, got {self.coils!r}")
        if self.target not in (1, 2):
            raise ValueError(f"target must be 1 or 2, got {self.target!r}")

    @property
    def sign(self) -> float:
        """s = sign * P is the localization on the target: -P for target 2, +P for target 1."""
        return -1.0 if self.target == 2 else 1.0

    def currents(self, t, E, P, Q, g: Gains):
        """(i1, i2) in A at time t (s) for the observed E (rad^2/s^2), P, Q."""
        zero = jnp.zeros_like(E)
        if self.law == "none":
            i1, i2 = zero, zero
        elif self.law == "open_loop":
            c = g.A + g.B * jnp.sin(jnp.pi * t / g.tk) ** 2 + zero  # (19)
            i1, i2 = (c, -c) if self.coils == "opposite" else (c, zero)
        else:
            gain = g.i0 if self.law == "feedback" else g.i0 * (1.0 - jnp.exp(-g.eta * E))
            i1, i2 = -gain * Q, gain * Q  # (22), (24)
        if self.target == 1:
            i1, i2 = i2, i1
        return i1, i2
