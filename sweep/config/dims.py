"""The grid's dimensions in store order: the initial state (E0, P0, Delta0), then the chosen
law's gains, then the extras as the [grid] names them; with their CF attributes."""

from __future__ import annotations

import math

import kernels as K

#: the initial-state dimensions: (units, long_name, lowest value, highest value, rule)
INITIAL_DIMS: dict[str, tuple[str, str, float, float, str]] = {
    "E0": ("rad2 s-2", "initial excitation E(0), trace of the energy matrix (9)", 0.0, math.inf,
           "E0 > 0"),
    "P0": ("1", "initial energy distribution P(0), eq. (13)", -1.0, 1.0, "-1 <= P0 <= 1"),
    "Delta0": ("rad", "initial phase shift Delta(0)", -math.inf, math.inf, ""),
}  # fmt: skip
#: the dimensions every store of an earlier version has, in its order (the feedback laws'
#: gains were dimensions of every sweep): such stores keep opening and resuming
LEGACY_CORE_DIMS = ("E0", "P0", "Delta0", "i0", "eta")
#: the default control law
DEFAULT_LAW = "feedback_decay"


#: realism keys a grid may sweep: name -> (units, long_name)
REALISM_DIMS: dict[str, tuple[str, str]] = {
    "update_period": ("s", "control update period of the zero-order hold, realism.update_period"),
    "encoder_step": ("degree", "encoder quantization step of the angles, realism.encoder_step"),
    "noise_std": ("degree", "standard deviation of the angle noise, realism.noise_std"),
    "velocity_filter": ("s", "time constant of the velocity estimate, realism.velocity_filter"),
    "i_max": ("A", "driver current limit, realism.i_max"),
    "v_max": ("V", "supply voltage limit of the coil driver, realism.v_max"),
}


def spread_dims() -> dict[str, tuple[str, str]]:
    """spread_dims() -> {"<param>_rel" or "<param>_abs": (units, long_name)}: the grid
    dimensions that sweep the spread of an uncertain parameter."""
    out = {}
    for f in K.RIG_FIELDS:
        units, long_name = K.RIG_ATTRS[f]
        out[f"{f}_rel"] = ("1", f"relative spread of {f} ({long_name}), uncertainty.params.{f}")
        out[f"{f}_abs"] = (units, f"absolute spread of {f} ({long_name}), uncertainty.params.{f}")
    return out


def law_dims(law: str | K.ControlLaw) -> tuple[str, ...]:
    """law_dims(law) -> the dimensions of the law's gains, in its record's order: every sweep
    of that law has them (one the grid omits takes the [control] value)."""
    record = K.LAWS[law] if isinstance(law, str) else law
    return tuple(g.name for g in record.gains if g.sweepable)


def core_dims(law: str | K.ControlLaw) -> tuple[str, ...]:
    """core_dims(law) -> the dimensions every sweep of ``law`` has: the initial state, then the
    law's gains."""
    return (*INITIAL_DIMS, *law_dims(law))


def extra_dims() -> tuple[str, ...]:
    """extra_dims() -> the names a [grid] may sweep besides the initial state.

    Returns
    -------
    tuple of str
        Every sweepable gain of a registered control law (kernels.LAWS: another law's gain
        takes one value), the Table 2/Table 1 rig values (kernels.RIG_FIELDS), the spreads of
        uncertain parameters (``<param>_rel``, ``<param>_abs``) and the realism settings
        (``REALISM_DIMS``).
    """
    gains = [n for n, g in K.gain_specs().items() if g.sweepable]
    return (*gains, *K.RIG_FIELDS, *spread_dims(), *REALISM_DIMS)


def dim_attrs() -> dict[str, tuple[str, str]]:
    """dim_attrs() -> the coordinate CF attributes of every grid dimension.

    Returns
    -------
    dict of str to (str, str)
        {dim: (units, long_name)}: the initial state, the gains (from their law records),
        the rig values (kernels.RIG_ATTRS), the spreads and the realism settings.
    """
    out = {k: v[:2] for k, v in INITIAL_DIMS.items()}
    out.update({n: (g.units, g.long_name) for n, g in K.gain_specs().items()})
    out.update(K.RIG_ATTRS)
    out.update(spread_dims())
    out.update(REALISM_DIMS)
    return out
