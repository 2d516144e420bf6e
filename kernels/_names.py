"""Names importable without JAX: the per-trajectory status codes (the ``status`` metric) and
the friction smoothings of the full model."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["FRICTION_SMOOTHINGS", "STATUS_MEANINGS", "Status"]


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


#: the smooth signs that can replace sgn in the full model's friction (7), the first the
#: default: tanh(v / eps) and v / sqrt(v^2 + eps^2) (kernels.smooth_sgn, model.friction_smoothing)
FRICTION_SMOOTHINGS = ("tanh", "algebraic")
