"""[shock]: the settings of a minimal fatal shock search (`sweep shock`, sweep.studies.shock)."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import field_validator, model_validator

from .fields import StrictSection, key

#: ``shock.at`` relative to localization: "t_reach + X" (X in s, >= 0)
AT_PATTERN = re.compile(r"^\s*t_reach\s*\+\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*$")
#: the norms of a kick: the energy (9) of the whole perturbation, or of a velocity-only one
NORMS = ("energy", "velocity")


class ShockSection(StrictSection):
    """[shock]: when the kick comes, its norm, the magnitudes tried and the directions drawn.

    A kick's magnitude is the energy (9) of the perturbation alone, 1/2 (dv1^2 + dv2^2 +
    Omega^2 (dphi1^2 + dphi2^2)) in rad^2 s^-2 with the plant's Omega; a direction is a
    point of the unit sphere of that norm (norm = "velocity": dphi = 0).
    """

    at: float | str = key(
        "t_reach + 2", units="s",
        doc='when the kick comes: "t_reach + X" (X s after the point localized) or an '
        "absolute time (s)",
    )  # fmt: skip
    norm: Literal["energy", "velocity"] = key(
        "energy", doc="the kick's sphere: every state component (energy), or a push of the "
        "velocities only (velocity)",
    )  # fmt: skip
    max: float = key(
        10.0, gt=0, units="rad2 s-2",
        doc="the largest magnitude tried (energy of the kick, (9)); a direction that survives "
        "it is unbroken",
    )  # fmt: skip
    min: float = key(
        1e-3, gt=0, units="rad2 s-2",
        doc="the smallest magnitude tried: a direction that fails there is broken at min "
        "(its minimal fatal shock is at most min); must be below max",
    )  # fmt: skip
    directions: int = key(16, ge=1, le=4096, doc="directions drawn on the sphere per point")
    bisections: int = key(
        10, ge=1, le=40, doc="bisection steps on the magnitude per direction, geometric "
        "between min and max: the bracket's ratio hi / lo is (max / min)^(2^-bisections)",
    )  # fmt: skip
    seed: int = key(0, ge=0, lt=2**64, doc="seed of the directions' Philox draws")
    quantile: float = key(
        0.05, gt=0, lt=1, doc="the spread over directions: this quantile of the fatal "
        "magnitudes (the magnitude that breaks this share of the directions)",
    )  # fmt: skip

    @field_validator("at")
    @classmethod
    def _at(cls, v):
        if isinstance(v, bool):
            raise ValueError(f'shock.at = {v!r}: give "t_reach + X" or a time in s')
        if isinstance(v, (int, float)):
            if not v > 0:
                raise ValueError(f"shock.at = {v!r}: an absolute time must be > 0 s")
            return float(v)
        if AT_PATTERN.match(v) is None:
            raise ValueError(
                f'shock.at = {v!r}: allowed: "t_reach + X" (X >= 0, in s) or a time > 0 in s'
            )
        return v

    @model_validator(mode="after")
    def _range(self):
        if not self.min < self.max:
            raise ValueError(f"shock.min = {self.min} must be below shock.max = {self.max}")
        return self

    @property
    def ratio(self) -> float:
        """The largest hi / lo of a bracket after the bisections."""
        return (self.max / self.min) ** (0.5**self.bisections)

    @property
    def after_reach(self) -> float | None:
        """X of ``at = "t_reach + X"`` (s), or None for an absolute time."""
        if isinstance(self.at, float):
            return None
        return float(AT_PATTERN.match(self.at).group(1))
