"""Control laws as records: coil currents (A) as pure functions of the observed state.

A law is one pure function ``currents(t, obs, gains, params, **options) -> (i1, i2)``
(``obs`` an ``Observation``: E, P, Q) plus one ``ControlLaw`` record (its gains with units,
defaults and valid ranges, and its static options), registered in ``LAWS``. The config
schema ([control] keys, their ranges, which grid dimensions a law ignores), the store's
coordinate attributes and the CLI help are built from the records. Built in:

none: i1 = i2 = 0.   open_loop (19): c(t) = A + B sin^2(pi t / tk), coils "opposite"
(i2 = -i1 = -c) or "first" (i1 = c, i2 = 0).   feedback (22): i1 = -i0 Q, i2 = +i0 Q.
feedback_decay (24): (22) times (1 - exp(-eta E)).

``Controller`` binds a law to its options and the target pendulum; target = 1 mirrors every
law (i1 <-> i2) and the success test (s = +P). This module imports without JAX (the law
functions use ``jnp`` only when traced).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ._lazy import jnp
from ._registry import Registry

if TYPE_CHECKING:
    from ._params import ArrayLike, ModelParams

__all__ = [
    "CONTROL_KEYS",
    "I_MAX",
    "LAWS",
    "ControlLaw",
    "Controller",
    "Gain",
    "Gains",
    "Observation",
    "Option",
    "gain_specs",
    "option_specs",
    "register_law",
]

#: control gains by name: floats or arrays broadcastable to the batch, in a plain dict (a JAX
#: pytree), e.g. ``Gains(i0=0.35, eta=0.2)``; each law's record says which names it reads
Gains = dict[str, "ArrayLike"]

#: keys of [control] that are not gains or options
CONTROL_KEYS = ("law", "target")

#: the gains dict's entry for the driver's current limit (A): with it, ``Controller.currents``
#: clips the law's currents at +-i_max; without it, the law's currents are what it computes
I_MAX = "i_max"


class Observation(NamedTuple):
    """What a control law sees: the observed descriptors, each of shape (B,) or ()."""

    E: Any  # energy matrix trace (9), rad^2/s^2
    P: Any  # energy share (13), unitless
    Q: Any  # coherency (23), unitless


@dataclass(frozen=True)
class Gain:
    """One gain of a control law: a float the config sets and a sweep may grid.

    Parameters
    ----------
    name : str
        Config key ([control] and [grid]) and key of the gains dict.
    units : str
        UDUNITS string of the value ("A", "s", "s2 rad-2", "1").
    long_name : str
        CF long_name of the grid coordinate, with the paper's equation number.
    default : float
        Value when the config does not give one.
    ge, gt, le, lt : float, optional
        Valid range (>=, >, <=, <), checked in [control] and on every grid value.
    sweepable : bool
        Whether [grid] may list several values of it.
    """

    name: str
    units: str
    long_name: str
    default: float
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    sweepable: bool = True

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ValueError(f"gain name {self.name!r} must be a Python identifier")
        if self.violation(self.default):
            raise ValueError(f"gain {self.name}: default {self.default!r} breaks {self.rule}")

    @property
    def rule(self) -> str:
        """The valid range as text, e.g. "i0 >= 0" or "any real number"."""
        parts = [
            f"{op} {v:g}"
            for op, v in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt))
            if v is not None
        ]
        return f"{self.name} " + " and ".join(parts) if parts else "any real number"

    def violation(self, value: float) -> bool:
        """True if ``value`` is not finite or outside the valid range."""
        v = float(value)
        return (
            not math.isfinite(v)
            or (self.ge is not None and not v >= self.ge)
            or (self.gt is not None and not v > self.gt)
            or (self.le is not None and not v <= self.le)
            or (self.lt is not None and not v < self.lt)
        )


@dataclass(frozen=True)
class Option:
    """A static choice of a law (a string, fixed for a whole sweep), passed to ``currents``
    as a keyword argument: e.g. open_loop's ``coils``.

    Parameters
    ----------
    name : str
        Config key ([control]) and keyword of ``currents``.
    choices : tuple of str
        The allowed values.
    default : str
        One of the choices.
    long_name : str
        What each choice does, for docs and error messages.

    Raises
    ------
    ValueError
        The default is not one of the choices.
    """

    name: str
    choices: tuple[str, ...]
    default: str
    long_name: str = ""

    def __post_init__(self):
        if self.default not in self.choices:
            raise ValueError(f"option {self.name}: default {self.default!r} not in {self.choices}")


@dataclass(frozen=True)
class ControlLaw:
    """One control law: a pure function and what it reads.

    Parameters
    ----------
    name : str
        The config's ``control.law`` value.
    currents : callable
        ``currents(t, obs, gains, params, **options) -> (i1, i2)``: t in s (float or
        array); ``obs`` an ``Observation`` (E in rad^2/s^2, P, Q unitless: the observed
        descriptors (9), (13), (23) of shape (B,) or ()); ``gains`` a dict with one entry
        per gain of the record; ``params`` the ``ModelParams`` of the rig; the options as
        keyword arguments. Returns the coil currents in A (positive repels), broadcastable
        to E. Written for target pendulum 2; ``Controller`` mirrors it for target 1. Must be
        traceable by JAX (no Python branches on array values).
    gains : tuple of Gain
        The gains it reads. A gain shared by several laws (i0) has one spec.
    options : tuple of Option
        Its static choices.
    description : str
        One line with the paper's equation, for docs and CLI help.
    formula : str
        The currents as a LaTeX formula (for target pendulum 2), for the config reference
        (docs/CONFIG.md); empty for none.
    peak : callable, optional
        ``peak(gains) -> A``: the largest |current| the law can command with these gains,
        for any state and time (0-d or (B,), numpy); a current limit at or above it cannot
        bind and is dropped (``Controller.limit``). None: unknown, a limit is always applied.
    off : tuple of (str, float)
        Gain values at which the law commands no current at all: the free system, which
        views put beside the controlled one (feedback: i0 = 0; open loop: A = B = 0). Empty
        for a law that never commands a current, or whose free system no gain reaches.
    """

    name: str
    currents: Callable[..., tuple[Any, Any]]
    gains: tuple[Gain, ...] = ()
    options: tuple[Option, ...] = ()
    description: str = ""
    formula: str = ""
    peak: Callable[[Mapping[str, Any]], Any] | None = None
    off: tuple[tuple[str, float], ...] = ()

    def __post_init__(self):
        for name, _ in self.off:
            if name not in self.gain_names:
                raise ValueError(f"control law {self.name!r}: off names {name!r}, no gain of it")

    def gain(self, name: str) -> Gain | None:
        """The record's gain of that name, or None."""
        return next((g for g in self.gains if g.name == name), None)

    @property
    def gain_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gains)

    @property
    def option_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.options)


def _check_law(law: ControlLaw, others: Registry[ControlLaw]) -> None:
    names = [*law.gain_names, *law.option_names]
    if len(set(names)) != len(names):
        raise ValueError(f"control law {law.name!r}: a gain or option name is used twice")
    for name in names:
        if name in CONTROL_KEYS:
            raise ValueError(f"control law {law.name!r}: {name!r} is a reserved [control] key")
    for other in others.values():
        for g in law.gains:
            og = other.gain(g.name)
            if og is not None and og != g:
                raise ValueError(
                    f"control law {law.name!r}: gain {g.name!r} differs from the gain of that "
                    f"name of law {other.name!r} ({g} != {og}); a shared gain has one spec"
                )
            if g.name in other.option_names:
                raise ValueError(f"control law {law.name!r}: {g.name!r} is an option elsewhere")
        for o in law.options:
            oo = next((x for x in other.options if x.name == o.name), None)
            if (oo is not None and oo != o) or other.gain(o.name) is not None:
                raise ValueError(f"control law {law.name!r}: option {o.name!r} differs elsewhere")


#: every control law by name, in registration order
LAWS: Registry[ControlLaw] = Registry("control law", _check_law)


def register_law(law: ControlLaw, *, replace: bool = False) -> ControlLaw:
    """register_law(law, *, replace=False) -> law: make a law available to configs.

    Parameters
    ----------
    law : ControlLaw
    replace : bool
        Replace a registered law of the same name.

    Returns
    -------
    ControlLaw
        ``law``.

    Raises
    ------
    ValueError
        The name is taken (and ``replace`` is false), or a gain clashes with the gain of the
        same name of another law.
    """
    return LAWS.register(law, replace=replace)


def gain_specs() -> dict[str, Gain]:
    """gain_specs() -> {name: Gain} of every gain of every registered law, in registration
    order (a shared gain once)."""
    out: dict[str, Gain] = {}
    for law in LAWS.values():
        for g in law.gains:
            out.setdefault(g.name, g)
    return out


def option_specs() -> dict[str, Option]:
    """option_specs() -> {name: Option} of every option of every registered law."""
    out: dict[str, Option] = {}
    for law in LAWS.values():
        for o in law.options:
            out.setdefault(o.name, o)
    return out


@dataclass(frozen=True, init=False)
class Controller:
    """Controller(law="feedback", target=2, **options): a law bound to its static choices.

    Hashable (a static argument of the jitted integrator).

    Parameters
    ----------
    law : str or ControlLaw
        A registered name, or the record itself (records travel with sweep tasks, so a worker
        needs no registry).
    target : {1, 2}
        The pendulum that should hold the energy; 1 mirrors the law (coils swapped) and the
        success test (s = +P instead of -P).
    **options : str
        The law's static options (default: each option's default).

    Raises
    ------
    UnknownNameError
        ``law`` is a name no law is registered under.
    ValueError
        An option the law does not have or a value outside its choices, or a target other
        than 1 or 2.
    """

    law: ControlLaw
    target: int
    options: tuple[tuple[str, str], ...]

    def __init__(self, law: str | ControlLaw = "feedback", target: int = 2, **options: str):
        record = LAWS[law] if isinstance(law, str) else law
        if target not in (1, 2):
            raise ValueError(f"target must be 1 or 2, got {target!r}")
        values = {}
        for o in record.options:
            value = options.pop(o.name, o.default)
            if value not in o.choices:
                raise ValueError(f"{o.name} must be one of {o.choices}, got {value!r}")
            values[o.name] = value
        if options:
            raise ValueError(
                f"control law {record.name!r} has no option {', '.join(map(repr, options))}; "
                f"its options: {', '.join(record.option_names) or 'none'}"
            )
        object.__setattr__(self, "law", record)
        object.__setattr__(self, "target", int(target))
        object.__setattr__(self, "options", tuple(values.items()))

    @property
    def name(self) -> str:
        return self.law.name

    @property
    def sign(self) -> float:
        """s = sign * P is the localization on the target: -P for target 2, +P for target 1."""
        return -1.0 if self.target == 2 else 1.0

    def gains_of(self, gains: Mapping[str, ArrayLike] | None) -> Gains:
        """gains_of(gains) -> the law's gains: given values, record defaults for the rest.

        Parameters
        ----------
        gains : mapping of str to float or array, or None
            May hold other laws' gains (ignored) and ``i_max``, the driver's current limit
            (A; ``limit`` decides whether it is applied).

        Returns
        -------
        dict of str to float or array
            One entry per gain of the law, in the record's order, then ``i_max`` if given.

        Raises
        ------
        ValueError
            A name that is a gain of no law (a misspelling); other laws' gains are ignored.
        """
        gains = dict(gains or {})
        known = {*gain_specs(), *self.law.gain_names, I_MAX}
        unknown = [k for k in gains if k not in known]
        if unknown:
            raise ValueError(
                f"unknown gains {unknown}; control law {self.name!r} reads "
                f"{', '.join(self.law.gain_names) or 'none'}"
            )
        out = {g.name: gains[g.name] if g.name in gains else g.default for g in self.law.gains}
        if I_MAX in gains:
            out[I_MAX] = gains[I_MAX]
        return out

    def limit(self, gains: Gains) -> Gains:
        """limit(gains) -> the gains with the current limit the loop applies.

        A limit the law cannot reach (``i_max >= law.peak(gains)`` on every lane) is dropped:
        the currents are then computed, bit for bit, as without a limit (a clip in the
        program would change how XLA fuses and contracts the arithmetic around it, and the
        last bits with it).

        Parameters
        ----------
        gains : dict
            ``gains_of``'s output (host values, not traced).

        Returns
        -------
        dict
        """
        out = dict(gains)
        if I_MAX in out and self.law.peak is not None:
            peak = np.asarray(self.law.peak(out), np.float64)
            if np.all(np.asarray(out[I_MAX], np.float64) >= peak):
                del out[I_MAX]
        return out

    def currents(self, t, obs, gains: Mapping[str, ArrayLike], params: ModelParams):
        """currents(t, obs, gains, params) -> (i1, i2) for the observed state.

        Parameters
        ----------
        t : float or array
            Time, s.
        obs : Observation or tuple (E, P, Q)
            Observed descriptors, shape (B,) or (): rad^2/s^2, unitless, unitless.
        gains : mapping of str to float or array
            Every gain of the law (see ``gains_of``), 0-d or (B,); with ``i_max`` (A) the
            currents are clipped to +-i_max.
        params : ModelParams

        Returns
        -------
        tuple of array
            Coil currents in A, broadcastable to E; target 1 swaps the law's coils.
        """
        i1, i2 = self.law.currents(t, Observation(*obs), gains, params, **dict(self.options))
        if self.target == 1:
            i1, i2 = i2, i1
        if I_MAX in gains:  # the driver's limit, a runtime value (``limit``)
            lim = gains[I_MAX]
            i1, i2 = jnp.clip(i1, -lim, lim), jnp.clip(i2, -lim, lim)
        return i1, i2


# -- the built-in laws ---------------------------------------------------------------------


def _none(t, obs, gains, params):
    zero = jnp.zeros_like(obs.E)
    return zero, zero


def _open_loop(t, obs, gains, params, *, coils="opposite"):
    zero = jnp.zeros_like(obs.E)
    c = gains["A"] + gains["B"] * jnp.sin(jnp.pi * t / gains["tk"]) ** 2 + zero  # (19)
    return (c, -c) if coils == "opposite" else (c, zero)


def _feedback(t, obs, gains, params):
    gain = gains["i0"]
    return -gain * obs.Q, gain * obs.Q  # (22)


def _feedback_decay(t, obs, gains, params):
    gain = gains["i0"] * (1.0 - jnp.exp(-gains["eta"] * obs.E))
    return -gain * obs.Q, gain * obs.Q  # (24)


I0 = Gain("i0", "A", "feedback current amplitude i0, eqs. (22)/(24)", 0.35, ge=0.0)
ETA = Gain("eta", "s2 rad-2", "energy decay factor eta of the feedback, eq. (24)", 0.2, ge=0.0)


def _feedback_peak(gains):  # |Q| <= 1 and 0 <= 1 - exp(-eta E) < 1
    return np.abs(np.asarray(gains["i0"], np.float64))


def _open_loop_peak(gains):  # sin^2 in [0, 1]: c(t) between A and A + B
    A, B = np.asarray(gains["A"], np.float64), np.asarray(gains["B"], np.float64)
    return np.maximum(np.abs(A), np.abs(A + B))


register_law(
    ControlLaw(
        "none",
        _none,
        description="no current: i1 = i2 = 0",
        formula=r"i_1 = i_2 = 0",
        peak=lambda gains: 0.0,
    )
)
register_law(
    ControlLaw(
        "open_loop",
        _open_loop,
        gains=(
            Gain("A", "A", "open-loop current offset A, eq. (19)", 0.0),
            Gain("B", "A", "open-loop current swing B, eq. (19)", 0.0),
            Gain("tk", "s", "open-loop period t_k, eq. (19)", 40.0, gt=0.0),
        ),
        options=(
            Option(
                "coils",
                ("opposite", "first"),
                "opposite",
                "opposite: i2 = -i1 (Figs. 5, 10); first: i2 = 0 (Figs. 7, 8)",
            ),
        ),
        description="(19): i1 = A + B sin^2(pi t / tk), i2 = -i1 or 0",
        formula=r"c(t) = A + B \sin^2\!\left(\frac{\pi t}{t_k}\right), \qquad "
        r"i_1 = c(t), \quad i_2 = \begin{cases} -c(t) & \text{coils = opposite} \\ "
        r"0 & \text{coils = first} \end{cases}",
        peak=_open_loop_peak,
        off=(("A", 0.0), ("B", 0.0)),
    )
)
register_law(
    ControlLaw(
        "feedback",
        _feedback,
        (I0,),
        description="(22): i1 = -i0 Q, i2 = i0 Q",
        formula=r"i_1 = -i_0\, Q, \qquad i_2 = +i_0\, Q, \qquad Q = \cos\Delta \quad (23)",
        peak=_feedback_peak,
        off=(("i0", 0.0),),
    )
)
register_law(
    ControlLaw(
        "feedback_decay",
        _feedback_decay,
        (I0, ETA),
        description="(24): (22) times (1 - exp(-eta E))",
        formula=r"i_1 = -i_0 \left(1 - e^{-\eta E}\right) Q, \qquad "
        r"i_2 = +i_0 \left(1 - e^{-\eta E}\right) Q",
        peak=_feedback_peak,
        off=(("i0", 0.0),),
    )
)
