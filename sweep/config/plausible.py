"""Plausibility of a config: typical ranges beside the hard ones, and settings that make no
sense.

A value inside its key's hard range (the schema's) but outside the key's typical range
(``TYPICAL``) runs, with one warning line per key that names the key, the value and the
likely unit mistake (``plausibility_warnings``); `sweep run` prints it on stderr and the
store records it in its ``history``. A value that makes a setting meaningless is refused
(``check_meaningful``, a ValueError that ``Config`` turns into a ConfigError, exit 2): an
update period at or above t_end, an encoder step above a radian, a normal spread that puts
a parameter at or below zero with a probability above ``NEGATIVE_SHARE`` (its draws are
redrawn there, so the spread is no longer the one asked for).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

import kernels as K

from .grid import grid_values
from .units import units_text

#: the largest probability with which a normal spread may put a parameter at or below zero
NEGATIVE_SHARE = 0.01
#: one radian in degrees: the largest encoder step (realism.encoder_step is in degrees)
RADIAN_DEGREES = 180.0 / math.pi

_ANGLE = "angles are in radians; did you mean degrees?"
_MILLI_A = "currents are in amperes; did you mean milliamperes?"
_MILLI_S = "times are in seconds; did you mean milliseconds?"


@dataclass(frozen=True)
class Typical:
    """The typical range ``lo <= value <= hi`` of a config key (None: no bound on that side),
    in the key's ``units``, with the likely mistake below and above it."""

    name: str
    lo: float | None
    hi: float | None
    units: str
    below: str = ""
    above: str = ""
    #: compare |value| with the bounds (angles, whose sign is a direction)
    symmetric: bool = False

    def outside(self, value: float) -> str | None:
        """The likely mistake of ``value`` when it is outside the range, else None."""
        v = abs(value) if self.symmetric else value
        if self.lo is not None and v < self.lo:
            return self.below
        if self.hi is not None and v > self.hi * (1 + 1e-9):
            return self.above
        return None

    @property
    def rule(self) -> str:
        """The range as text ("|Delta0| <= 6.283", "0.01 <= encoder_step <= 5")."""
        name = f"|{self.name}|" if self.symmetric else self.name
        if self.lo is not None and self.hi is not None:
            return f"{self.lo:.4g} <= {name} <= {self.hi:.4g}"
        if self.lo is not None:
            return f"{name} >= {self.lo:.4g}"
        return f"{name} <= {self.hi:.4g}"


def _rig_typical() -> dict[str, Typical]:
    """A Table 2 / Table 1 value is typical within a factor of 20 of both presets'."""
    out = {}
    for name in K.RIG_FIELDS:
        values = [getattr(p, name) for p in K.PRESETS.values()]
        units = K.RIG_ATTRS[name][0]
        shown = " or ".join(f"{v:g}" for v in sorted(set(values)))
        hint = (
            f"{name} is in {units_text(units)} (Table 2: {shown}); check the unit (milli-, "
            "micro-) of the value"
        )
        out[name] = Typical(name, min(values) / 20, max(values) * 20, units, hint, hint)
    return out


#: the typical range of each key (by name; ``KEYS`` says where each name is a config key)
TYPICAL: dict[str, Typical] = {
    "Delta0": Typical("Delta0", None, 2 * math.pi, "rad", above=_ANGLE, symmetric=True),
    "phi1": Typical("phi1", None, math.pi, "rad", above=_ANGLE, symmetric=True),
    "phi2": Typical("phi2", None, math.pi, "rad", above=_ANGLE, symmetric=True),
    "v1": Typical(
        "v1",
        None,
        20.0,
        "rad s-1",
        above="velocities are in rad/s; did you mean degree/s?",
        symmetric=True,
    ),
    "v2": Typical(
        "v2",
        None,
        20.0,
        "rad s-1",
        above="velocities are in rad/s; did you mean degree/s?",
        symmetric=True,
    ),
    "i0": Typical("i0", None, 2.0, "A", above=_MILLI_A),
    "A": Typical("A", None, 2.0, "A", above=_MILLI_A, symmetric=True),
    "B": Typical("B", None, 2.0, "A", above=_MILLI_A, symmetric=True),
    "tk": Typical("tk", None, 1000.0, "s", above=_MILLI_S),
    "dt": Typical("dt", None, 0.01, "s", above=_MILLI_S),
    "update_period": Typical("update_period", None, 1.0, "s", above=_MILLI_S),
    "velocity_filter": Typical("velocity_filter", None, 0.1, "s", above=_MILLI_S),
    "encoder_step": Typical(
        "encoder_step",
        0.01,
        5.0,
        "degree",
        below="steps are in degrees (the rig's encoder: 0.36); did you give radians?",
        above="steps are in degrees (the rig's encoder: 0.36); did you give counts per "
        "revolution, or radians?",
    ),
    "noise_std": Typical(
        "noise_std",
        None,
        2.0,
        "degree",
        above="the angle noise is in degrees; above 2 degree it exceeds any encoder's",
    ),
    "i_max": Typical(
        "i_max",
        0.01,
        5.0,
        "A",
        above=_MILLI_A,
        below="currents are in amperes; a limit below 10 mA leaves the coils no current",
    ),
    "v_max": Typical("v_max", 0.1, 100.0, "V", above="voltages are in volts; did you mean mV?"),
    "rel": Typical(
        "rel",
        None,
        0.3,
        "1",
        above="rel is a fraction of the value (0.1 = 10 %); did you mean a percentage?",
    ),
    **_rig_typical(),
}

#: where each name of TYPICAL is a config key: the tables that hold it
KEYS: dict[str, tuple[str, ...]] = {
    "Delta0": ("simulate", "grid"),
    "phi1": ("simulate",),
    "phi2": ("simulate",),
    "v1": ("simulate",),
    "v2": ("simulate",),
    "i0": ("control", "grid"),
    "A": ("control", "grid"),
    "B": ("control", "grid"),
    "tk": ("control", "grid"),
    "dt": ("integrator",),
    **{
        n: ("realism", "grid")
        for n in ("update_period", "velocity_filter", "encoder_step", "noise_std", "i_max")
    },
    "v_max": ("realism", "grid"),
    **{n: ("model.params", "grid") for n in K.RIG_FIELDS},
}


def typical_keys() -> list[tuple[str, Typical]]:
    """(dotted key, Typical) of every config key with a typical range: those of ``KEYS``, and
    the rel spread of every uncertain parameter (``uncertainty.params.<p>.rel``,
    ``grid.<p>_rel``)."""
    out = [(f"{t}.{n}", TYPICAL[n]) for n, tables in KEYS.items() for t in tables]
    for p in K.RIG_FIELDS:
        out += [(f"uncertainty.params.{p}.rel", TYPICAL["rel"]), (f"grid.{p}_rel", TYPICAL["rel"])]
    return out


def _given(cfg: Any, dotted: str) -> np.ndarray | None:
    """The values a dotted key takes in cfg (None: unset)."""
    table, _, name = dotted.rpartition(".")
    if table == "grid":
        entries = cfg.grid.entries()
        return grid_values(name, entries[name]) if name in entries else None
    if table == "control":
        law = K.LAWS[cfg.control.law]
        if name not in law.gain_names:
            return None
        return np.array([float(cfg.control.value(name))])
    node: Any = cfg
    for part in table.split("."):
        node = getattr(node, part, None)
        if node is None:
            return None
    value = getattr(node, name, None)
    if value is None or isinstance(value, bool):
        return None
    return np.array([float(value)])


def plausibility_warnings(cfg: Any) -> list[str]:
    """plausibility_warnings(cfg) -> one line per key whose value (or a grid value) lies
    outside its typical range: "KEY = VALUE UNITS is outside the typical range RULE: the
    likely mistake"; [] for a plausible config."""
    out = []
    for dotted, typical in typical_keys():
        values = _given(cfg, dotted)
        if values is None:
            continue
        hints = [(v, typical.outside(float(v))) for v in values]
        bad = [(v, h) for v, h in hints if h is not None]
        if not bad:
            continue
        v, hint = max(bad, key=lambda vh: abs(vh[0]))
        units = "" if typical.units == "1" else f" {typical.units}"
        out.append(f"{dotted} = {v:g}{units} is outside the typical range {typical.rule}: {hint}")
    return out


def _spread_widths(cfg: Any, name: str, kind: str, width: float) -> tuple[str, np.ndarray]:
    entries = cfg.grid.entries()
    dim = f"{name}_{kind}"
    if dim in entries:
        return f"grid.{dim}", grid_values(dim, entries[dim])
    return f"uncertainty.params.{name}.{kind}", np.array([width])


def _nominal_min(cfg: Any, name: str) -> float:
    entries = cfg.grid.entries()
    if name in entries:
        return float(grid_values(name, entries[name]).min())
    given = getattr(cfg.model.params, name)
    return float(getattr(K.PRESETS[cfg.model.magnets], name) if given is None else given)


def check_meaningful(cfg: Any) -> None:
    """ValueError (one line naming the key, the value and what is allowed) for a setting
    that makes no sense: an update period >= integrator.t_end (the law would act at most
    once), an encoder step above one radian, a normal spread under which the parameter is
    <= 0 with a probability above NEGATIVE_SHARE."""
    t_end = cfg.integrator.t_end
    for dotted in ("realism.update_period", "grid.update_period"):
        values = _given(cfg, dotted)
        if values is not None and np.any(values >= t_end):
            v = float(values.max())
            raise ValueError(
                f"{dotted} = {v:g} s is at or above integrator.t_end = {t_end:g} s: the law "
                f"would be evaluated once and held for the whole run; allowed: update_period < "
                "t_end (periods are in seconds)"
            )
    for dotted in ("realism.encoder_step", "grid.encoder_step"):
        values = _given(cfg, dotted)
        if values is not None and np.any(values > RADIAN_DEGREES):
            v = float(values.max())
            raise ValueError(
                f"{dotted} = {v:g} degree is above one radian ({RADIAN_DEGREES:.4g} degree): no "
                "encoder measures the swing that coarsely; allowed: encoder_step <= "
                f"{RADIAN_DEGREES:.4g} (degrees; the rig's encoder: 0.36)"
            )
    if cfg.uncertainty is None:
        return
    z = -NormalDist().inv_cdf(NEGATIVE_SHARE)  # P(N(0, 1) < -z) = NEGATIVE_SHARE
    for name, spread in cfg.uncertainty.params.items():
        if spread.dist != "normal":
            continue  # uniform spreads are bounded: checked against the nominal value
        key, widths = _spread_widths(cfg, name, spread.kind, spread.value)
        w = float(widths.max())
        nominal = 1.0 if spread.kind == "rel" else _nominal_min(cfg, name)
        if w > 0 and nominal / w < z:
            share = NormalDist().cdf(-nominal / w)
            limit = f"{1 / z:.3g}" if spread.kind == "rel" else f"{nominal / z:.3g}"
            raise ValueError(
                f"{key} = {w:g}: a normal spread puts {name} at or below zero with probability "
                f"{100 * share:.3g} % (more than {100 * NEGATIVE_SHARE:g} %; those draws are "
                f"redrawn, which distorts the spread); allowed: {spread.kind} <= {limit}"
            )
