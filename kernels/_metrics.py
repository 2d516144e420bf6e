"""Metrics as records: what the integrator streams per trajectory (SPEC section 3).

A metric is one ``Metric`` record registered in ``METRICS``: its store dtype, fill value and
CF attributes, and how it is computed. A *carried* metric has ``init(step) -> value`` (at
t = 0) and ``update(value, step) -> value`` (after every RK step, inside the jitted loop, on
arrays of shape (B,)); a *derived* metric has only ``finish(None, outcome)``, computed once
from the trajectory's final verdict state. ``finish`` (numpy, after the loop) may also turn a
carried value into the reported one. The integrator's carry, the store schema, ``sweep
status`` and ``sweep simulate`` take their lists from ``METRICS``.

Semantics (docs/ARCHITECTURE.md): s = -P (target 2) or +P (target 1) after every step;
``success`` = reached, held and status ok (0, or 3: frozen at the singular boundary);
``held`` = given that s reached s_reach, it stayed >= s_hold at every step from t_reach to
t_stop; missing (fill value 255) where it was never reached. ``held`` thus differs from
``success`` where a reached, held trajectory ended with status 1 or 2.

This module imports without JAX (``jnp`` is loaded when the functions are traced).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ._lazy import jnp
from ._names import STATUS_MEANINGS, Status
from ._registry import Registry

if TYPE_CHECKING:
    from ._params import ModelParams

__all__ = [
    "METRICS",
    "SCREEN_METRICS",
    "Metric",
    "Outcome",
    "Step",
    "cf_attrs",
    "register_metric",
]


class Step(NamedTuple):
    """What a metric's ``init``/``update`` sees of one step; arrays of shape (B,) unless noted
    (each field is described where it is declared below).

    At ``init`` (t = 0): ``t = t_prev = 0.0``, ``taken`` = the trajectory starts valid
    (status 0), ``reached_now = reached`` = s(0) >= s_reach, ``frac = 0`` and the ``*_prev``
    fields equal the current ones.
    """

    t_prev: Any  #: time of the state before the step, s (array, or 0.0 at init)
    t: Any  #: time of the new state, s
    dt: Any  #: step, s (a 0-d array: a runtime argument of the compiled loop)
    E: Any  #: trace of the energy matrix (9) of the new state, rad^2/s^2
    P: Any  #: energy distribution (13), unitless
    Q: Any  #: coherency index (23), unitless
    i1: Any  #: coil currents at the new state, A
    i2: Any
    s: Any  #: share on the target pendulum, sign * P
    s_prev: Any  #: s of the last kept state (time t_prev)
    reached: Any  #: bool: s reached s_reach at or before this step
    taken: Any  #: bool: the step is kept (active, finite, valid); False leaves a value as is
    reached_now: Any  #: bool: s crossed s_reach in this step, at t_prev + frac dt
    frac: Any  #: fraction of the step where s crossed s_reach (linear interpolation)
    E_prev: Any  #: E, P and currents of the last kept state (time t_prev)
    P_prev: Any
    i1_prev: Any
    i2_prev: Any
    E0: Any  #: E(0)
    params: ModelParams  #: the rig (fields 0-d or (B,))
    gains: dict  #: the law's gains
    thresholds: Any  #: kernels.Thresholds


class Outcome(NamedTuple):
    """The final verdict state of each trajectory (numpy arrays of shape (B,)), for ``finish``.

    ``E_end`` (rad^2/s^2) and ``P_end`` are those of the last kept state (time t_stop), E0
    the initial E.
    """

    status: np.ndarray  #: int32 status codes (kernels.Status)
    reached: np.ndarray  #: bool: s reached s_reach
    lost: np.ndarray  #: bool: s fell below s_hold after reaching
    E_end: np.ndarray
    P_end: np.ndarray
    E0: np.ndarray


_DTYPES = ("float64", "float32", "uint8", "int8", "int32", "uint16")


def cf_attrs(units: str, long_name: str, flags: tuple[tuple[int, str], ...] = ()) -> dict:
    """cf_attrs(units, long_name, flags=()) -> a store variable's CF attributes: units,
    long_name and, for flag variables ((value, meaning) pairs), flag_values / flag_meanings."""
    out: dict[str, Any] = {"units": units, "long_name": long_name}
    if flags:
        out["flag_values"] = [int(v) for v, _ in flags]
        out["flag_meanings"] = " ".join(m for _, m in flags)
    return out


@dataclass(frozen=True)
class Metric:
    """One per-trajectory metric.

    Parameters
    ----------
    name : str
        Variable name in the store and in the dict ``integrate_metrics`` returns.
    dtype : str
        Store dtype ("float64", "uint8", ...); ``finish`` returns values castable to it.
    fill_value : float or int
        The value meaning "no value" (NaN for floats; 255 for uint8 flags).
    units, long_name : str
        CF attributes (UDUNITS units; "1" for unitless).
    flags : tuple of (int, str)
        For flag variables: (value, meaning) pairs -> CF flag_values / flag_meanings.
    declare_fill : bool
        The store declares ``fill_value`` as the variable's _FillValue (and as the zarr fill
        value), so that xarray reads it, and every point not computed yet, as missing (NaN);
        ``done`` tells the two apart. Every built-in metric declares it (a not-computed point
        must never read as success = 0 or status = ok); False keeps a fill value that is also
        a possible result out of the decoding.
    init, update : callable, optional
        Carried metrics: ``init(step) -> (B,) array`` and ``update(value, step) -> array``
        (pure JAX, elementwise per trajectory: never look at other lanes).
    finish : callable, optional
        ``finish(value, outcome) -> numpy array``: ``value`` is the carried value (None for
        a derived metric), ``outcome`` the final ``Outcome``. Default: the carried value.
    """

    name: str
    dtype: str
    fill_value: float | int
    units: str
    long_name: str
    flags: tuple[tuple[int, str], ...] = ()
    declare_fill: bool = True
    init: Callable[[Step], Any] | None = None
    update: Callable[[Any, Step], Any] | None = None
    finish: Callable[[Any, Outcome], Any] | None = None

    def __post_init__(self):
        if self.dtype not in _DTYPES:
            raise ValueError(f"metric {self.name!r}: dtype {self.dtype!r} not in {_DTYPES}")
        if (self.init is None) != (self.update is None):
            raise ValueError(f"metric {self.name!r}: give both init and update, or neither")
        if self.init is None and self.finish is None:
            raise ValueError(f"metric {self.name!r}: give init and update, or finish")
        kind = np.dtype(self.dtype).kind
        if kind in "iu":
            info = np.iinfo(self.dtype)
            if not (isinstance(self.fill_value, int) and info.min <= self.fill_value <= info.max):
                raise ValueError(
                    f"metric {self.name!r}: fill {self.fill_value!r} not a {self.dtype}"
                )
        elif self.flags:
            raise ValueError(f"metric {self.name!r}: flags need an integer dtype")

    @property
    def carried(self) -> bool:
        """Computed inside the loop (init/update), not only at the end."""
        return self.init is not None

    @property
    def attrs(self) -> dict[str, Any]:
        """CF attributes: units, long_name and, for flags, flag_values / flag_meanings."""
        return cf_attrs(self.units, self.long_name, self.flags)

    def result(self, value, outcome: Outcome) -> np.ndarray:
        """The reported value: ``finish(value, outcome)``, or the carried value."""
        if self.finish is None:
            return np.asarray(value)
        return np.asarray(self.finish(value, outcome))

    def decoded(self, value) -> Any:
        """``value`` as xarray reads it from a store: NaN where it is a declared fill value."""
        v = np.asarray(value)
        if self.declare_fill and v.dtype.kind in "iu":
            return np.where(v == self.fill_value, np.nan, v.astype(np.float64))
        return v


def _check_metric(metric: Metric, others: Registry[Metric]) -> None:
    if not isinstance(metric, Metric):
        raise TypeError(f"expected a kernels.Metric, got {type(metric).__name__}")


#: every metric by name, in store order
METRICS: Registry[Metric] = Registry("metric", _check_metric)


def register_metric(metric: Metric, *, replace: bool = False) -> Metric:
    """register_metric(metric, *, replace=False) -> metric: stream it in every sweep.

    Parameters
    ----------
    metric : Metric
    replace : bool
        Replace a registered metric of the same name.

    Returns
    -------
    Metric
        ``metric``.

    Raises
    ------
    ValueError
        The name is taken (and ``replace`` is false).
    """
    return METRICS.register(metric, replace=replace)


# -- the built-in metrics (SPEC section 3) -------------------------------------------------

_BOOL = ((0, "false"), (1, "true"))
_NAN = float("nan")


def _ok(o: Outcome) -> np.ndarray:
    return (o.status == Status.OK) | (o.status == Status.SINGULAR)


# Carried metrics: init(step) at t = 0, update(value, step) after each step. An update keeps
# the value of a trajectory whose step is not taken (jnp.where(st.taken, ...)).


def _t_reach_init(st: Step):
    return jnp.where(st.reached_now, jnp.zeros_like(st.E), jnp.full_like(st.E, jnp.nan))


def _t_reach_update(v, st: Step):
    return jnp.where(st.reached_now, st.t_prev + st.frac * st.dt, v)


def _E_reach_init(st: Step):
    return jnp.where(st.reached_now, jnp.zeros_like(st.E) + 1.0, jnp.full_like(st.E, jnp.nan))


def _E_reach_update(v, st: Step):
    return jnp.where(st.reached_now, (st.E_prev + st.frac * (st.E - st.E_prev)) / st.E0, v)


def _P_init(st: Step):
    return st.P


def _P_min_update(v, st: Step):
    return jnp.where(st.taken, jnp.minimum(v, st.P), v)


def _P_max_update(v, st: Step):
    return jnp.where(st.taken, jnp.maximum(v, st.P), v)


def _i_peak_init(st: Step):
    return jnp.maximum(jnp.abs(st.i1), jnp.abs(st.i2))


def _i_peak_update(v, st: Step):
    return jnp.where(st.taken, jnp.maximum(v, jnp.maximum(jnp.abs(st.i1), jnp.abs(st.i2))), v)


def _zero_init(st: Step):
    return jnp.zeros_like(st.E)


def _coil_energy_update(v, st: Step):
    """Trapezoid rule over the step: R (i1^2 + i2^2) at both ends, times dt / 2."""
    I2 = st.i1 * st.i1 + st.i2 * st.i2
    I2_prev = st.i1_prev * st.i1_prev + st.i2_prev * st.i2_prev
    return jnp.where(st.taken, v + (0.5 * st.dt) * st.params.R * (I2_prev + I2), v)


def _t_stop_update(v, st: Step):
    return jnp.where(st.taken, st.t, v)


# Derived metrics: finish(None, outcome), numpy, once at the end.


def _held(_, o: Outcome):
    return np.where(o.reached, ~o.lost, 255).astype(np.uint8)


def _success(_, o: Outcome):
    return (o.reached & ~o.lost & _ok(o)).astype(np.uint8)


def _P_end(_, o: Outcome):
    return o.P_end


def _E_end(_, o: Outcome):
    return o.E_end


def _status(_, o: Outcome):
    return o.status.astype(np.uint8)


for _metric in (
    Metric(
        "t_reach",
        "float64",
        _NAN,
        "s",
        "first time the target share s reaches s_reach (NaN: never)",
        init=_t_reach_init,
        update=_t_reach_update,
    ),
    Metric(
        "held",
        "uint8",
        255,
        "1",
        "given that s reached s_reach: s >= s_hold at every step from t_reach to t_stop "
        "(missing where never reached)",
        flags=_BOOL,
        finish=_held,
    ),
    Metric(
        "success",
        "uint8",
        255,
        "1",
        "energy localized on the target (reached and held)",
        flags=_BOOL,
        finish=_success,
    ),
    Metric(
        "E_reach",
        "float64",
        _NAN,
        "1",
        "E(t_reach)/E(0), share of the excitation left at t_reach",
        init=_E_reach_init,
        update=_E_reach_update,
    ),
    Metric(
        "P_min",
        "float64",
        _NAN,
        "1",
        "minimum of P(t) up to t_stop",
        init=_P_init,
        update=_P_min_update,
    ),
    Metric(
        "P_max",
        "float64",
        _NAN,
        "1",
        "maximum of P(t) up to t_stop",
        init=_P_init,
        update=_P_max_update,
    ),
    Metric("P_end", "float64", _NAN, "1", "P(t_stop), energy distribution (13)", finish=_P_end),
    Metric(
        "E_end",
        "float64",
        _NAN,
        "rad2 s-2",
        "E(t_stop), trace of the energy matrix (9)",
        finish=_E_end,
    ),
    Metric(
        "i_peak",
        "float64",
        _NAN,
        "A",
        "largest absolute coil current",
        init=_i_peak_init,
        update=_i_peak_update,
    ),
    Metric(
        "coil_energy",
        "float64",
        _NAN,
        "J",
        "coil Joule heat, integral of R (i1^2 + i2^2) dt",
        init=_zero_init,
        update=_coil_energy_update,
    ),
    Metric(
        "t_stop",
        "float64",
        _NAN,
        "s",
        "time of the last step taken: t_end, E < e_floor E(0), hold lost, or a status stop",
        init=_zero_init,
        update=_t_stop_update,
    ),
    Metric(
        "status",
        "uint8",
        255,
        "1",
        "trajectory status",
        flags=tuple((int(s), m) for s, m in STATUS_MEANINGS.items()),
        finish=_status,
    ),
):
    register_metric(_metric)
del _metric


# -- metrics a screen streams besides METRICS (the coarse screen's trust rule reads them) ------


def _s_low_init(st: Step):
    return jnp.where(st.reached, st.s, jnp.full_like(st.E, jnp.nan))


def _s_low_update(v, st: Step):
    return jnp.where(st.taken & st.reached, jnp.fmin(v, st.s), v)


#: records a sweep streams only where a product asks for them (by name), kept out of METRICS
#: so that every other store keeps its variables
SCREEN_METRICS: Registry[Metric] = Registry("screen metric", _check_metric)
SCREEN_METRICS.register(
    Metric(
        "s_low",
        "float64",
        _NAN,
        "1",
        "minimum of s from t_reach to t_stop (the hold margin is s_low - s_hold)",
        init=_s_low_init,
        update=_s_low_update,
    )
)
