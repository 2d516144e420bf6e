"""Names shared with the sweep layer, importable without JAX: the metrics the integrator
streams (SPEC section 3) and the per-trajectory status codes."""

from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    """Per-trajectory status codes (the ``status`` metric)."""

    OK = 0
    NONFINITE = 1
    INVALID = 2
    SINGULAR = 3

    @property
    def meaning(self) -> str:
        return STATUS_MEANINGS[self]


STATUS_MEANINGS = {
    Status.OK: "ok",
    Status.NONFINITE: "non_finite_state",
    Status.INVALID: "left_model_validity",
    Status.SINGULAR: "frozen_at_singular_boundary",
}


METRIC_NAMES = (
    "t_reach",
    "held",
    "success",
    "E_reach",
    "P_min",
    "P_max",
    "P_end",
    "E_end",
    "i_peak",
    "coil_energy",
    "t_stop",
    "status",
)
