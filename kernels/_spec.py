"""The records of an integration: what is static (``Spec``, ``Schedule``), what runs per lane
(``Inputs``, ``Loop``) and what a saved trajectory holds (``SaveAt``, ``Trajectory``).

A ``Spec`` is frozen and hashable, and specs built from equal parts compare equal: the
compiled programs are keyed by its step (``Spec.program``: model, controller, tableau, dt,
metric records), so every call with an equal spec, and every horizon, runs the programs
already compiled. Everything that may differ per lane (rig, gains, thresholds, the realistic
loop's observer rig and stages) is a runtime input: one program serves every rig and grid.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import KW_ONLY, dataclass
from typing import Any, NamedTuple

import numpy as np

from ._control import Controller
from ._lazy import jnp
from ._metrics import METRICS, Metric
from ._models import Model
from ._params import ArrayLike, ModelParams
from ._realism import Realism
from ._rk import RK4, ButcherTableau

__all__ = [
    "Inputs",
    "Kick",
    "Loop",
    "SaveAt",
    "Schedule",
    "Spec",
    "Thresholds",
    "Trajectory",
    "n_steps_for",
]

#: simulated time (s) between two compactions of the batch (integrate_metrics), but at least
#: MIN_SEGMENT_STEPS steps: a segment costs a dispatch and a host sync, which the averaged
#: model's coarse steps would otherwise pay every few steps (benchmarks/RESULTS.md)
SEGMENT_TIME = 0.5
MIN_SEGMENT_STEPS = 20
#: lanes of one block of the early-exit loop (integrate_metrics): the batch is advanced block
#: by block, each block leaving its segment as soon as none of its trajectories is active, and
#: compaction packs the active trajectories into the leading blocks, so that one compiled
#: program serves every compaction level (benchmarks/RESULTS.md: the block width measured)
BLOCK_LANES = 256

#: narrowest batch the kernels run (see integrate_metrics)
MIN_WIDTH = 8

#: RK steps per iteration of the early-exit loop (integrate_metrics): XLA:CPU runs every
#: fusion of a loop body as one kernel call, with a fixed cost per call that a block pays
#: once per step; with two steps per iteration XLA fuses the first step's carry updates into
#: the second step's kernels, so a step calls fewer kernels (benchmarks/RESULTS.md, the notes
#: on L43). A step past the segment's end is taken by no lane: a step with every lane
#: inactive changes no value.
STEPS_PER_ITERATION = 2


class Thresholds(NamedTuple):
    """Success and validity thresholds (SPEC section 3); floats or batch arrays.

    Parameters
    ----------
    s_reach : float or array
        Share s on the target that counts as localized (unitless).
    s_hold : float or array
        The share the hold must keep after t_reach.
    e_floor : float or array
        Stop when E < e_floor E(0).
    phi_max : float or array
        Validity bound of the cubic gravity term, rad (status 2 beyond).
    p_singular : float or array
        |P| at which the (E, P, Delta) form stops (status 3).
    """

    s_reach: ArrayLike = 0.9
    s_hold: ArrayLike = 0.5
    e_floor: ArrayLike = 0.01
    phi_max: ArrayLike = 1.2
    p_singular: ArrayLike = 0.999


def n_steps_for(dt: float, t_end: float) -> int:
    """n_steps_for(dt, t_end) -> number of RK steps to t_end.

    Parameters
    ----------
    dt, t_end : float
        Step and horizon, s.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        t_end is not a positive whole number of steps (to 1e-9 relative).
    """
    n = round(t_end / dt)
    if n < 1 or abs(n * dt - t_end) > 1e-9 * max(1.0, t_end):
        raise ValueError(f"t_end = {t_end} must be a positive whole multiple of dt = {dt}")
    return n


def metric_records(metrics: Sequence[Metric | str] | None) -> tuple[Metric, ...]:
    """The metric records of names or records (None: every registered one, in order)."""
    if metrics is None:
        return tuple(METRICS.values())
    out = tuple(METRICS[m] if isinstance(m, str) else m for m in metrics)
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise ValueError(f"metrics named twice in {names}")
    return out


class Program(NamedTuple):
    """The static argument of the compiled programs: what one step computes. The horizon,
    the step and the dtype are not part of it (the number of steps is a runtime value or a
    static argument of its own, the step a runtime scalar, ``Spec.step``, the arrays carry
    their dtype), so a new t_end or dt compiles no new step. ``dt`` is None in the static
    key; inside a compiled program it holds the traced step.
    """

    model: Model
    controller: Controller
    tableau: ButcherTableau
    dt: Any
    metrics: tuple[Metric, ...]


@dataclass(frozen=True)
class Spec:
    """Spec(model, controller, *, dt, t_end, tableau=RK4, metrics=None, dtype="float64"): the
    static parts of an integration.

    Frozen and hashable; specs built from equal parts compare equal and share their compiled
    programs.

    Parameters
    ----------
    model : Model
        The form to integrate (``FULL``, ``ENVELOPE``, ``EPD``).
    controller : Controller
        Law, options and target.
    dt, t_end : float
        Step and horizon, s; t_end a whole number of steps, t_n = n dt.
    tableau : ButcherTableau
        The explicit RK scheme (default ``RK4``).
    metrics : sequence of Metric or str, optional
        The metric records to stream (default: every one registered when the spec is built,
        ``METRICS``); held as a tuple of records.
    dtype : numpy dtype-like
        The computation's precision, "float64" or "float32"; held as its name. Initial
        states and inputs are converted to it.

    Raises
    ------
    ValueError
        t_end not a positive whole number of steps, or a metric named twice.
    UnknownNameError
        A metric name no record is registered under.
    """

    model: Model
    controller: Controller
    _: KW_ONLY
    dt: float
    t_end: float
    tableau: ButcherTableau = RK4
    metrics: tuple[Metric, ...] = None  # type: ignore[assignment]  # None: every registered
    dtype: str = "float64"

    def __post_init__(self):
        object.__setattr__(self, "dt", float(self.dt))
        object.__setattr__(self, "t_end", float(self.t_end))
        object.__setattr__(self, "metrics", metric_records(self.metrics))
        object.__setattr__(self, "dtype", np.dtype(self.dtype).name)
        n_steps_for(self.dt, self.t_end)

    @property
    def n_steps(self) -> int:
        """The number of RK steps to t_end."""
        return n_steps_for(self.dt, self.t_end)

    @property
    def program(self) -> Program:
        """The static argument of the compiled programs (what a step computes, without the
        horizon and the step itself)."""
        return Program(self.model, self.controller, self.tableau, None, self.metrics)

    def step(self, dtype):
        """The step dt (s) as the compiled programs' runtime argument: a 0-d array of the
        computation's dtype."""
        return jnp.asarray(self.dt, dtype)


class Schedule(NamedTuple):
    """How ``integrate_metrics`` runs the steps; no field changes a value.

    Parameters
    ----------
    early_exit : bool
        Advance in segments of ``segment_steps`` steps (default: the steps of SEGMENT_TIME =
        0.5 s, at least MIN_SEGMENT_STEPS), block by block (``block_lanes`` lanes, default
        BLOCK_LANES or the batch rounded up to a power of two if narrower), each block leaving
        its segment as soon as none of its trajectories is active; between segments the
        active trajectories are packed into the leading blocks, and only those run (never
        fewer lanes than ``min_bucket``). False: every step for every lane (the reference).
    segment_steps, min_bucket, block_lanes : int, optional
    steps_per_iteration : int
        RK steps per iteration of the early-exit loop (default STEPS_PER_ITERATION).
    """

    early_exit: bool = True
    segment_steps: int | None = None
    min_bucket: int | None = None
    block_lanes: int | None = None
    steps_per_iteration: int = STEPS_PER_ITERATION


class Kick(NamedTuple):
    """A state perturbation at one step of each trajectory (a push, a shock).

    Parameters
    ----------
    step : int or array (B,)
        The step number n_k >= 1: the state at t = n_k dt is replaced by the kicked one
        before its verdict, its observation and the law's currents are computed (a step
        number past the horizon never kicks).
    du : array, shape (4,) or (4, B)
        The kick in energy coordinates (Omega dphi1, dv1, Omega dphi2, dv2), rad/s with the
        plant's Omega: the energy (9) of the kick alone is |du|^2 / 2, rad^2/s^2.
        ``Model.kick`` maps it onto the model's state.
    """

    step: ArrayLike
    du: ArrayLike


class Inputs(NamedTuple):
    """The runtime inputs of a batch: each field 0-d (uniform) or broadcastable to (B,).

    Parameters
    ----------
    params : ModelParams
        The plant's rig (``model_params``).
    gains : mapping of str to float or array, optional
        The law's gains; missing ones take the record defaults (``Controller.gains_of``);
        ``i_max`` (A) is the driver's current limit.
    thresholds : Thresholds, optional
        Default ``Thresholds()``; unused by a saved trajectory, which runs to t_end.
    kick : Kick, optional
        A state perturbation at a step of each trajectory; None (default): none, and the
        programs are those of no kick.
    s0 : float or array, optional
        The exact share s = sign P at t = 0 where the caller knows it (a grid's sign * P0,
        when the plant's own rig maps the initial state); the verdict at t = 0 (reached iff
        s >= s_reach) reads it instead of the s that the rounded state y0 gives. None: from
        y0.
    """

    params: ModelParams
    gains: Mapping[str, ArrayLike] | None = None
    thresholds: Thresholds | None = None
    kick: Kick | None = None
    s0: ArrayLike | None = None


class Loop(NamedTuple):
    """The realistic loop (kernels._realism, docs/ROBUSTNESS.md): what differs from the ideal
    controller, fields 0-d or broadcastable to (B,).

    Parameters
    ----------
    observer : ModelParams, optional
        The rig the controller assumes (an uncertain plant's nominal rig): the law sees
        ``model.observe_by(y, params, observer)`` and gets these params; the metrics stay in
        the plant's own energy variables. None: the plant's rig.
    realism : Realism, optional
        Sensor and actuator stages; None or every field None: none.

    With neither, the loop is the ideal one and is computed exactly as without a Loop.
    """

    observer: ModelParams | None = None
    realism: Realism | None = None

    @property
    def ideal(self) -> bool:
        """No observer rig and no stage on."""
        return self.observer is None and not (self.realism or Realism()).active


class SaveAt(NamedTuple):
    """What ``integrate_trajectory`` saves (as diffrax's SaveAt).

    Parameters
    ----------
    dt : float
        Saving interval, s: the state at t = 0, dt, 2 dt, ..., t_end (a whole number of
        steps; t_end a whole number of it).
    currents : bool
        Also the coil currents (A) at each save. A realistic loop always returns the ones
        the plant carried (the held command or the coil state); the ideal loop, on request,
        the law's currents on the saved state.
    """

    dt: float
    currents: bool = False


class Trajectory(NamedTuple):
    """One saved trajectory (``integrate_trajectory``).

    Parameters
    ----------
    t : numpy.ndarray, shape (T,)
        Times, s.
    y : numpy.ndarray, shape (T, n_state)
        The plant's states.
    currents : numpy.ndarray, shape (T, 2), or None
        The coil currents i1, i2 at each save, A (see ``SaveAt.currents``).
    """

    t: np.ndarray
    y: np.ndarray
    currents: Any = None
