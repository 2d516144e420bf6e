"""Table 2 presets and the rig parameter record, importable without JAX (the sweep layer's
config validation and store templates need the names, not the arithmetic).

Units follow the paper: angles in rad, time in s, torques in N m, currents in A.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:  # not from ._params, which imports this module
    from jax import Array

    ArrayLike = Array | float

__all__ = ["PRESETS", "RIG_ATTRS", "RIG_FIELDS", "RigParams"]


class RigParams(NamedTuple):
    """Table 2 values (plus the coil of Table 1). Fields may be floats or batch arrays.

    Parameters
    ----------
    a : float or array
        Magnetic potential strength (2), N m rad / A.
    b : float or array
        Its width (2), rad^2.
    c1, c2 : float or array
        Coulomb friction torques, N m.
    ce : float or array
        Coupling-spring damping, N m s / rad.
    ke : float or array
        Coupling stiffness, N m / rad.
    J : float or array
        Moment of inertia, kg m^2.
    mgs : float or array
        Gravity torque, N m.
    R : float or array
        Coil resistance, ohm (Table 1).
    L : float or array
        Coil inductance, H (Table 1).
    """

    a: ArrayLike
    b: ArrayLike
    c1: ArrayLike
    c2: ArrayLike
    ce: ArrayLike
    ke: ArrayLike
    J: ArrayLike
    mgs: ArrayLike
    R: ArrayLike = 10.9
    L: ArrayLike = 22e-3


#: Table 2 of the paper, "Large magnets" and "Small magnets" columns.
PRESETS: dict[str, RigParams] = {
    "large": RigParams(
        a=8.036e-3,
        b=30.810e-3,
        c1=2.500e-4,
        c2=1.600e-4,
        ce=9.615e-6,
        ke=3.999e-3,
        J=6.787e-4,
        mgs=5.840e-2,
    ),
    "small": RigParams(
        a=3.635e-3,
        b=43.366e-3,
        c1=3.114e-4,
        c2=2.705e-4,
        ce=9.615e-6,
        ke=3.999e-3,
        J=5.675e-4,
        mgs=5.018e-2,
    ),
}

#: Names of RigParams fields a config may override.
RIG_FIELDS: tuple[str, ...] = RigParams._fields

#: (units, long_name) of every RigParams field, for grid coordinates and uncertainty tables
RIG_ATTRS: dict[str, tuple[str, str]] = {
    "a": ("N m rad A-1", "magnetic potential strength a, eq. (2)"),
    "b": ("rad2", "magnetic potential width b, eq. (2)"),
    "c1": ("N m", "dry friction torque of pendulum 1"),
    "c2": ("N m", "dry friction torque of pendulum 2"),
    "ce": ("N m s rad-1", "coupling spring damping"),
    "ke": ("N m rad-1", "coupling spring stiffness"),
    "J": ("kg m2", "pendulum moment of inertia"),
    "mgs": ("N m", "gravity torque mgs"),
    "R": ("ohm", "coil resistance"),
    "L": ("H", "coil inductance"),
}
assert tuple(RIG_ATTRS) == RIG_FIELDS, "every rig field has its attributes"
