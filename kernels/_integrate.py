"""Batched fixed-step integration that streams the success metrics (SPEC section 3).

A batch is a state array of shape (n_state, B) plus parameters and gains broadcastable to (B,).
Every trajectory advances on the same time grid t_n = n dt; a trajectory whose verdict is
decided (energy floor, hold lost, a status code) is frozen and costs no further work once the
batch is compacted (``integrate_metrics`` with ``early_exit=True``). No trajectory is stored.
The per-step arithmetic of a trajectory never looks at any other trajectory, so its metrics
are independent of the batch it shares and of how that batch is compacted.

The closed loop is composed of parts: the plant (``Model.rhs`` with the rig's
``ModelParams``), the observation (``Model.observe``: the (E, P, Q) the controller and the
metrics see), the law (``Controller.currents``) and the actuation (the coil currents enter
the plant as they are). The carry holds the verdict state (``_Core``) and one value per
carried metric record (``kernels.METRICS``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._control import Controller
from ._metrics import METRICS, Metric, Outcome, Step
from ._models import ANGLES, Model
from ._names import Status
from ._params import ArrayLike, ModelParams
from ._philox import NoiseKey
from ._realism import Realism, estimate, measure
from ._rk import RK4, ButcherTableau, rk_step
from ._setup import check_dtype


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
#: fusion of a loop body as one kernel call, with a fixed cost per call that a 256-lane block
#: pays once per step; with two steps per iteration XLA fuses the first step's carry updates
#: into the second step's kernels (about 40 kernel calls per step become 28): 1.15 x faster
#: on one core of an AMD EPYC Zen 4 (avx512f) under the AVX2 limit, 1.11 x natively
#: (benchmarks/RESULTS.md, notes on L43). A
#: step past the segment's end is taken by no lane: a step with every lane inactive changes
#: no value.
STEPS_PER_ITERATION = 2


class _Core(NamedTuple):
    """The verdict state of each trajectory, shape (B,) per field (y: the model's state)."""

    y: jax.Array
    active: jax.Array
    status: jax.Array
    reached: jax.Array
    lost: jax.Array
    E0: jax.Array
    E_end: jax.Array  # E, P of the last step taken (time t_stop)
    P_end: jax.Array
    i1: jax.Array  # currents at the carried state: stage 1 of the next step reuses them
    i2: jax.Array


class _Loop(NamedTuple):
    """The realistic loop's inputs, constant per trajectory (leaves 0-d or (B,)): carried
    with the state so that compaction gathers them with it."""

    observer: ModelParams | None  # the rig the controller assumes; None: the plant's
    realism: Realism


class _Carry(NamedTuple):
    core: _Core
    metrics: tuple  # one value per carried metric, in record order
    ctl: Any = None  # the realistic loop's controller memory (_Ctl), else None
    loop: _Loop | None = None  # the realistic loop's inputs, else None (the ideal loop)


def _closed_loop(model: Model, controller: Controller, p: ModelParams, g, rows=False):
    rhs = model.rhs_rows if rows else model.rhs

    def f(t, y):
        E, P, Q = model.observe(y, p)  # observation
        i1, i2 = controller.currents(t, E, P, Q, g, p)  # law
        return rhs(t, y, p, i1, i2)  # actuation: the currents enter the plant as they are

    return f


def closed_loop(
    model: Model,
    controller: Controller,
    params: ModelParams,
    gains: Mapping[str, ArrayLike],
    rows: bool = False,
):
    """closed_loop(model, controller, params, gains) -> f(t, y): the model's vector field
    driven by the controller's currents, eq. (6) or (17).

    Parameters
    ----------
    model : Model
    controller : Controller
    params : ModelParams
    gains : mapping of str to float or array
        Gains by name (``Controller.gains_of`` fills the law's defaults).
    rows : bool
        Models with ``rhs_rows``: y and f(t, y) are tuples of rows.

    Returns
    -------
    callable
        ``f(t, y) -> dy/dt``, y of shape (n_state, ...).
    """
    return _closed_loop(model, controller, params, controller.gains_of(gains), rows)


def _rk_step(model, controller, tableau, p, g, t, y, dt, currents=None):
    """One RK step of the closed loop on the model's internal state (see ``_internal``).

    ``currents``: (i1, i2) already known at (t, y); stage 1 (c_1 = 0 in every explicit
    tableau) then skips the observation and the law.
    """
    rows = model.rhs_rows is not None
    f = _closed_loop(model, controller, p, g, rows=rows)
    k1 = None
    if currents is not None:
        k1 = (model.rhs_rows if rows else model.rhs)(t, y, p, *currents)
    return rk_step(f, t, y, dt, tableau, k1=k1)


def _internal(model: Model, y):
    """The state as the integrator carries it: a tuple of rows for models with ``rhs_rows``,
    else the stacked (n_state, ...) array."""
    return tuple(y[i] for i in range(model.n_state)) if model.rhs_rows is not None else y


def _stacked(y):
    return jnp.stack(y) if isinstance(y, tuple) else y


def _all_finite(y):
    if isinstance(y, tuple):
        ok = jnp.isfinite(y[0])
        for row in y[1:]:
            ok = ok & jnp.isfinite(row)
        return ok
    return jnp.all(jnp.isfinite(y), axis=0)


def _select(mask, a, b):
    return jax.tree_util.tree_map(lambda u, v: jnp.where(mask, u, v), a, b)


def _carried(metrics: tuple[Metric, ...]) -> tuple[Metric, ...]:
    return tuple(m for m in metrics if m.carried)


def _view(prev: _Core, t_prev, t, dt, obs, taken, reached_now, frac, p, g, th) -> Step:
    """The metrics' view of a step from the core before it (``prev``: the last kept state)
    and the new state's observation ``obs`` = (E, P, Q, i1, i2, s)."""
    E, P, Q, i1, i2, s = obs
    return Step(
        t_prev=t_prev,
        t=t,
        dt=dt,
        E=E,
        P=P,
        Q=Q,
        i1=i1,
        i2=i2,
        s=s,
        taken=taken,
        reached_now=reached_now,
        frac=frac,
        E_prev=prev.E_end,
        P_prev=prev.P_end,
        i1_prev=prev.i1,
        i2_prev=prev.i2,
        E0=prev.E0,
        params=p,
        gains=g,
        thresholds=th,
    )


def _init_carry(model, controller, dt, metrics, y0, p, g, th) -> _Carry:
    E, P, Q = model.observe(y0, p)
    i1, i2 = controller.currents(0.0, E, P, Q, g, p)
    return _init_core(model, controller, dt, metrics, y0, p, g, th, (E, P, Q), (i1, i2))


def _init_core(model, controller, dt, metrics, y0, p, g, th, obs, currents) -> _Carry:
    """The carry at t = 0 from the plant's observation ``obs`` = (E, P, Q) (the metrics')
    and the currents the plant starts with."""
    E, P, Q = obs
    i1, i2 = currents
    s = controller.sign * P
    finite = _all_finite(y0) & jnp.isfinite(E) & jnp.isfinite(P) & (E > 0)
    valid = model.amplitude(y0, p) <= th.phi_max
    singular = (jnp.abs(P) >= th.p_singular) if model.singular else jnp.zeros_like(finite)
    status = jnp.where(
        ~finite, Status.NONFINITE, jnp.where(~valid, Status.INVALID, jnp.where(singular, 3, 0))
    ).astype(jnp.int32)
    reached = finite & valid & (s >= th.s_reach)
    zero = jnp.zeros_like(E)
    # currents of a law that ignores the state (none, open loop) may be 0-d: widen to (B,)
    i1, i2 = i1 + zero, i2 + zero
    core = _Core(
        y=y0,
        active=status == 0,
        status=status,
        reached=reached,
        lost=jnp.zeros_like(reached),
        E0=E,
        E_end=E,
        P_end=P,
        i1=i1,
        i2=i2,
    )
    st = _view(core, 0.0, 0.0, dt, (E, P, Q, i1, i2, s), core.active, reached, zero, p, g, th)
    return _Carry(core, tuple(m.init(st) for m in _carried(metrics)))


def _step(model, controller, tableau, dt, metrics, p, g, th, n, c: _Carry) -> _Carry:
    """Advance every trajectory of the batch by one RK step and update its metrics."""
    if c.loop is not None:  # the realistic loop (static: the carry's structure)
        return _step_real(model, controller, tableau, dt, metrics, p, g, th, n, c)
    core = c.core
    t = jnp.asarray(n, core.E0.dtype) * dt
    y_new = _rk_step(model, controller, tableau, p, g, t, core.y, dt, currents=(core.i1, core.i2))
    # the plant's energy variables: the metrics' and, here, also the controller's observation
    E, P, Q = model.observe(y_new, p)
    i1, i2 = controller.currents(t + dt, E, P, Q, g, p)
    core, values, _ = _judge(
        model, controller, dt, metrics, p, g, th, c, t, y_new, (E, P, Q), (i1, i2), (i1, i2)
    )
    return _Carry(core, values)


def _judge(model, controller, dt, metrics, p, g, th, c, t, y_new, obs, i_left, i_right):
    """The verdict of one step and the metrics' update, from the new state ``y_new`` (time
    t + dt) and its observation ``obs`` = (E, P, Q) in the plant's own energy variables.

    ``i_left``: the currents at the end of the step (the metrics' view: held commands keep
    their value up to the step's end); ``i_right``: the currents the next step starts with
    (the carry's). Returns (core, metric values, taken).
    """
    core = c.core
    t_new = t + dt
    E, P, Q = obs
    s = controller.sign * P
    finite = _all_finite(y_new) & jnp.isfinite(E) & jnp.isfinite(P)
    valid = model.amplitude(y_new, p) <= th.phi_max
    take = core.active & finite & valid
    if model.singular:
        # the (E, P, Delta) form's state turns non-finite only at its coordinate singularities
        # (|P| -> 1, where sqrt(1 - P^2) -> 0, or E -> 0): a step that ends non-finite reached
        # the singular boundary within the step, like one that ends at |P| >= p_singular
        singular = (take & (jnp.abs(P) >= th.p_singular)) | (core.active & ~finite)
        nonfinite = jnp.zeros_like(take)
    else:
        singular = jnp.zeros_like(take)
        nonfinite = core.active & ~finite
    # E_end, P_end and (i1, i2) of the core belong to the last step taken (time t)
    s_prev = controller.sign * core.P_end
    new_reach = take & ~core.reached & (s >= th.s_reach)
    frac = jnp.clip((th.s_reach - s_prev) / (s - s_prev), 0.0, 1.0)
    reached = core.reached | new_reach
    lost_now = take & reached & (s < th.s_hold)
    floor = take & (E < th.e_floor * core.E0)
    status = jnp.where(
        nonfinite,
        Status.NONFINITE,
        jnp.where(
            core.active & finite & ~valid,
            Status.INVALID,
            jnp.where(singular, Status.SINGULAR, core.status),
        ),
    ).astype(core.status.dtype)
    stop = ~take | floor | lost_now | singular
    i1, i2 = i_left
    st = _view(core, t, t_new, dt, (E, P, Q, i1, i2, s), take, new_reach, frac, p, g, th)
    values = tuple(m.update(v, st) for m, v in zip(_carried(metrics), c.metrics, strict=True))
    core = _Core(
        y=_select(take, y_new, core.y),
        active=core.active & ~stop,
        status=status,
        reached=reached,
        lost=core.lost | lost_now,
        E0=core.E0,
        E_end=jnp.where(take, E, core.E_end),
        P_end=jnp.where(take, P, core.P_end),
        i1=jnp.where(take, i_right[0], core.i1),
        i2=jnp.where(take, i_right[1], core.i2),
    )
    return core, values, take


# -- the realistic loop: a controller that assumes another rig, sensors, hold, limits, coil --


class _Ctl(NamedTuple):
    """Controller memory of the realistic loop, (B,) per field; None where that stage is off.

    u: the command at the carried time (A, after the limits): held until the next update in
    a sampled loop, the law's output at the carried state otherwise. phi, phi_b: the measured
    angles (rad) at the carried time and one step before; v: the velocity estimates (rad/s)
    at the carried time (sensor stage).
    """

    u1: jax.Array
    u2: jax.Array
    phi1: jax.Array | None = None
    phi2: jax.Array | None = None
    phi1_b: jax.Array | None = None
    phi2_b: jax.Array | None = None
    v1: jax.Array | None = None
    v2: jax.Array | None = None


def _controller_view(model, y, p, pc, rz: Realism, obs, measured):
    """The (E, P, Q) the controller computes: from the measured angles and estimated
    velocities (sensor stage; with the observer's rig), else from the exact state as an
    observer of the rig ``pc`` reads it (None: the plant's own rig, i.e. ``obs``)."""
    po = p if pc is None else pc
    if rz.sensing:
        phi1, v1, phi2, v2 = measured
        return model.observe(jnp.stack([phi1, v1, phi2, v2]), po)
    if pc is None:
        return obs
    return model.observe_by(y, p, pc)


def _command(model, controller, p, g, pc, t, view):
    """The law's currents on the controller's view (A; the controller's current limit
    included)."""
    po = p if pc is None else pc
    E, P, Q = view
    return controller.currents(t, E, P, Q, g, po)


def _init_real(model, controller, dt, metrics, y0, p, g, th, pc, rz: Realism) -> _Carry:
    obs = model.observe(y0, p)
    zero = jnp.zeros_like(obs[0])
    measured, back = (None,) * 4, (None, None)
    if rz.sensing:  # the estimator starts settled: true velocities, angles extrapolated back
        phi1, phi2 = measure(y0[0], y0[2], rz, 0)
        v1, v2 = y0[1] + zero, y0[3] + zero
        measured, back = (phi1, v1, phi2, v2), (phi1 - dt * v1, phi2 - dt * v2)
    view = _controller_view(model, y0, p, pc, rz, obs, measured)
    u1, u2 = _command(model, controller, p, g, pc, 0.0, view)
    u1, u2 = u1 + zero, u2 + zero
    # the coil starts settled at its first command; a held command applies from t = 0
    c = _init_core(model, controller, dt, metrics, y0, p, g, th, obs, (u1, u2))
    if not (rz.sampled or rz.coil):  # a continuous controller keeps no memory
        return c
    phi1, v1, phi2, v2 = measured
    return c._replace(ctl=_Ctl(u1, u2, phi1, phi2, back[0], back[1], v1, v2))


def _step_real(model, controller, tableau, dt, metrics, p, g, th, n, c: _Carry) -> _Carry:
    """One step of the realistic loop (kernels._realism): the plant over the step with the
    held command, the coil states or the continuous law at every RK stage; then the
    metrics in the plant's own energy variables and the controller at the new instant."""
    core, ctl = c.core, c.ctl
    pc, rz = c.loop
    t = jnp.asarray(n, core.E0.dtype) * dt
    rhs = model.rhs_rows if model.rhs_rows is not None else model.rhs

    def law_at(t_, y_):  # the continuous controller at an RK stage
        obs_ = model.observe(y_, p) if pc is None else model.observe_by(y_, p, pc)
        return _command(model, controller, p, g, pc, t_, obs_)

    if rz.coil:  # L di/dt = R (u - i): two more states, stepped with the plant
        rate = p.R / rz.coil_L

        def f(t_, state):
            y_, (j1, j2) = state
            u1, u2 = (ctl.u1, ctl.u2) if rz.sampled else law_at(t_, y_)
            return rhs(t_, y_, p, j1, j2), (rate * (u1 - j1), rate * (u2 - j2))

        k1 = (
            rhs(t, core.y, p, core.i1, core.i2),
            (rate * (ctl.u1 - core.i1), rate * (ctl.u2 - core.i2)),
        )
        y_new, coil = rk_step(f, t, (core.y, (core.i1, core.i2)), dt, tableau, k1=k1)
    elif rz.sampled:  # zero-order hold: the held command over the whole step
        y_new = rk_step(lambda t_, y_: rhs(t_, y_, p, ctl.u1, ctl.u2), t, core.y, dt, tableau)
    else:
        k1 = rhs(t, core.y, p, core.i1, core.i2)
        y_new = rk_step(lambda t_, y_: rhs(t_, y_, p, *law_at(t_, y_)), t, core.y, dt, tableau, k1)
    obs = model.observe(y_new, p)  # the plant's own energy variables: the metrics'
    measured, back = (None,) * 4, (None, None)
    if rz.sensing:
        phi1, phi2 = measure(y_new[0], y_new[2], rz, n + 1)
        v1 = estimate(phi1, ctl.phi1, ctl.phi1_b, ctl.v1, rz, dt)
        v2 = estimate(phi2, ctl.phi2, ctl.phi2_b, ctl.v2, rz, dt)
        measured, back = (phi1, v1, phi2, v2), (ctl.phi1, ctl.phi2)
    view = _controller_view(model, y_new, p, pc, rz, obs, measured)
    u1, u2 = _command(model, controller, p, g, pc, t + dt, view)
    if rz.sampled and rz.update_every is not None:
        due = jnp.remainder(n + 1, rz.update_every) == 0
        u1, u2 = jnp.where(due, u1, ctl.u1), jnp.where(due, u2, ctl.u2)
    if rz.coil:
        i_left = i_right = coil
    elif rz.sampled:
        i_left, i_right = (ctl.u1, ctl.u2), (u1, u2)
    else:
        i_left = i_right = (u1, u2)
    core_new, values, take = _judge(
        model, controller, dt, metrics, p, g, th, c, t, y_new, obs, i_left, i_right
    )
    if ctl is None:
        return _Carry(core_new, values, None, c.loop)
    phi1, v1, phi2, v2 = measured
    ctl_new = _select(take, _Ctl(u1, u2, phi1, phi2, back[0], back[1], v1, v2), ctl)
    return _Carry(core_new, values, ctl_new, c.loop)


_STATIC = ("model", "controller", "tableau", "dt", "metrics")


@partial(jax.jit, static_argnames=("model", "controller", "dt", "metrics"))
def _init(model, controller, dt, metrics, y0, p, g, th, n_valid, loop=None):
    """The carry at t = 0; lanes from n_valid on (padding) start inactive; ``loop`` (a _Loop,
    or None for the ideal loop) rides in it."""
    y0 = _internal(model, y0)
    if loop is None:
        c = _init_carry(model, controller, dt, metrics, y0, p, g, th)
    else:
        c = _init_real(model, controller, dt, metrics, y0, p, g, th, loop.observer, loop.realism)
        c = c._replace(loop=loop)
    active = c.core.active & (jnp.arange(c.core.active.shape[-1]) < n_valid)
    return c._replace(core=c.core._replace(active=active))


def _lanes(tree, start, width: int):
    """The lanes start..start+width-1 (last axis) of every leaf; 0-d leaves are shared."""
    return jax.tree_util.tree_map(
        lambda v: v if v.ndim == 0 else jax.lax.dynamic_slice_in_dim(v, start, width, v.ndim - 1),
        tree,
    )


@partial(jax.jit, static_argnames=(*_STATIC, "width", "unroll"), donate_argnames=("carry",))
def _advance(model, controller, tableau, dt, metrics, width, p, g, th, carry, n_start, n_stop,
             n_blocks, unroll=STEPS_PER_ITERATION):  # fmt: skip
    """Steps n_start..n_stop-1 of the first n_blocks blocks of ``width`` lanes, block by block,
    ``unroll`` steps per loop iteration; a block leaves the loop as soon as none of its
    trajectories is active. One program for every n_blocks: compaction never compiles a new
    shape."""

    def block(b, carry):
        start = b * width
        pb, gb, tb, cb = _lanes((p, g, th, carry), start, width)

        def cond(state):
            n, c = state
            return (n < n_stop) & jnp.any(c.core.active)

        def body(state):
            n, c = state
            c = _step(model, controller, tableau, dt, metrics, pb, gb, tb, n, c)
            for k in range(1, unroll):  # steps past n_stop: every lane inactive for them
                inside = n + k < n_stop
                active = c.core.active
                c = c._replace(core=c.core._replace(active=active & inside))
                c = _step(model, controller, tableau, dt, metrics, pb, gb, tb, n + k, c)
                after = jnp.where(inside, c.core.active, active)
                c = c._replace(core=c.core._replace(active=after))
            return n + unroll, c

        _, cb = jax.lax.while_loop(cond, body, (n_start, cb))
        return jax.tree_util.tree_map(  # 0-d leaves (uniform loop inputs) never change
            lambda v, u: (
                u if v.ndim == 0 else jax.lax.dynamic_update_slice_in_dim(v, u, start, v.ndim - 1)
            ),
            carry,
            cb,
        )

    return jax.lax.fori_loop(0, n_blocks, block, carry)


@partial(jax.jit, static_argnames=(*_STATIC, "n_steps"))
def _advance_all(model, controller, tableau, dt, metrics, n_steps, p, g, th, carry):
    """All n_steps steps for every trajectory, no early exit (the reference path)."""

    def body(n, c):
        return _step(model, controller, tableau, dt, metrics, p, g, th, n, c)

    return jax.lax.fori_loop(0, n_steps, body, carry)


def _finish(c: _Carry, metrics: tuple[Metric, ...], n_points: int) -> dict[str, np.ndarray]:
    """The metrics of the first n_points trajectories from the final carry (numpy)."""
    c = jax.tree_util.tree_map(lambda v: np.asarray(v)[..., :n_points], (c.core, c.metrics))
    core = c[0]
    outcome = Outcome(core.status, core.reached, core.lost, core.E_end, core.P_end, core.E0)
    values = iter(c[1])
    return {m.name: m.result(next(values) if m.carried else None, outcome) for m in metrics}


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


def _batch_tree(tree, B: int, dtype):
    """Leaves as arrays of ``dtype``: per-trajectory leaves broadcast to (B,), uniform
    (0-d) leaves kept 0-d, so the step multiplies by one scalar instead of streaming a
    (B,) array per parameter and stage (benchmarks/RESULTS.md)."""

    def leaf(v):
        v = jnp.asarray(v, dtype)
        return v if v.ndim == 0 else jnp.broadcast_to(v, (B,))

    return jax.tree_util.tree_map(leaf, tree)


@jax.jit
def _take_lanes(tree, sel):
    """tree with its lanes (last axis) picked by ``sel``; 0-d leaves are shared by all lanes.

    One compiled gather for the whole tree: indexing each leaf eagerly costs a dispatch per
    leaf, which for the averaged model's short chunks dominated the run time.
    """
    return jax.tree_util.tree_map(
        lambda v: v if v.ndim == 0 else jnp.take(v, sel, axis=-1, mode="clip"), tree
    )


def _input_dtype(y0) -> np.dtype:
    dtype = getattr(y0, "dtype", None)
    return check_dtype(dtype if dtype is not None else np.asarray(y0).dtype)


def _metric_records(metrics: Sequence[Metric | str] | None) -> tuple[Metric, ...]:
    if metrics is None:
        return tuple(METRICS.values())
    out = tuple(METRICS[m] if isinstance(m, str) else m for m in metrics)
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise ValueError(f"metrics named twice in {names}")
    return out


def integrate_metrics(
    model: Model,
    controller: Controller,
    y0,
    params: ModelParams,
    gains: Mapping[str, ArrayLike],
    *,
    dt: float,
    t_end: float,
    thresholds: Thresholds | None = None,
    early_exit: bool = True,
    segment_steps: int | None = None,
    min_bucket: int | None = None,
    block_lanes: int | None = None,
    steps_per_iteration: int = STEPS_PER_ITERATION,
    tableau: ButcherTableau = RK4,
    metrics: Sequence[Metric | str] | None = None,
    observer_params: ModelParams | None = None,
    realism: Realism | None = None,
) -> dict[str, np.ndarray]:
    """integrate_metrics(model, controller, y0, params, gains, *, dt, t_end, ...) -> metrics.

    Parameters
    ----------
    model : Model
        The form to integrate (``FULL``, ``ENVELOPE``, ``EPD``).
    controller : Controller
        Law, options and target.
    y0 : array, shape (n_state, B)
        Initial states; its dtype (float64 or float32) is the computation's.
    params : ModelParams
        Fields 0-d (uniform) or broadcastable to (B,).
    gains : mapping of str to float or array
        The law's gains (0-d or (B,)); missing ones take the record defaults.
    dt, t_end : float
        Step and horizon, s; t_end must be a whole number of steps.
    thresholds : Thresholds, optional
        Default ``Thresholds()``; fields 0-d or (B,).
    early_exit : bool
        Advance in segments of ``segment_steps`` steps (default: the steps of SEGMENT_TIME =
        0.5 s, at least MIN_SEGMENT_STEPS), block by block (``block_lanes`` lanes, default
        BLOCK_LANES or the batch rounded up to a power of two if narrower), each block leaving
        its segment as soon as none of its trajectories is active; between segments the
        active trajectories are packed into the leading blocks, and only those run (never
        fewer lanes than ``min_bucket``). Never changes a value.
    steps_per_iteration : int
        RK steps per iteration of the early-exit loop (default STEPS_PER_ITERATION); never
        changes a value.
    tableau : ButcherTableau
        The explicit RK scheme (default ``RK4``).
    metrics : sequence of Metric or str, optional
        The metric records to stream (default: every registered one, ``METRICS``).
    observer_params : ModelParams, optional
        The rig the controller assumes (an uncertain plant's nominal rig): the law sees
        ``model.observe_by(y, params, observer_params)`` and gets these params; the metrics
        stay in the plant's (``params``) own energy variables. None: the plant's rig.
    realism : Realism, optional
        Sensor and actuator stages (kernels._realism); None or all fields None: the ideal
        loop, computed exactly as without it.

    Returns
    -------
    dict of str to numpy.ndarray
        One array of shape (B,) per metric, in record order, of the record's dtype (floats in
        the computation's dtype).

    Raises
    ------
    ValueError
        y0 of the wrong shape, t_end not a whole number of steps, unknown gains, a realism
        stage missing what it needs or a sensor stage on a model whose state is not the
        angles.
    PrecisionError
        float64 asked for while JAX float64 is off (call ``kernels.configure_jax()``).
    """
    dtype = _input_dtype(y0)
    y0 = jnp.asarray(y0, dtype)
    if y0.ndim != 2 or y0.shape[0] != model.n_state:
        raise ValueError(f"y0 must have shape ({model.n_state}, B), got {y0.shape}")
    records = _metric_records(metrics)
    n_points = y0.shape[1]
    n_steps = n_steps_for(dt, t_end)
    if segment_steps is None:
        segment_steps = max(MIN_SEGMENT_STEPS, round(SEGMENT_TIME / dt))
    # XLA compiles batches narrower than a few lanes differently (bitwise different results);
    # padding to MIN_WIDTH keeps every trajectory on the same code path whatever its batch,
    # and the early-exit loop pads to whole blocks (all of one width: one code path)
    B = max(n_points, MIN_WIDTH)
    if early_exit:
        width = block_lanes or min(BLOCK_LANES, 1 << (B - 1).bit_length())
        if width < MIN_WIDTH:
            raise ValueError(f"block_lanes = {width} must be at least {MIN_WIDTH}")
        if not (isinstance(steps_per_iteration, int) and steps_per_iteration >= 1):
            raise ValueError(
                f"steps_per_iteration = {steps_per_iteration!r} must be a whole number >= 1"
            )
        B = -(-B // width) * width
    p = _batch_tree(params, n_points, dtype)
    loop = _loop_inputs(model, observer_params, realism, n_points, dtype)
    g = controller.limit(controller.gains_of(gains))
    g = _batch_tree(g, n_points, dtype)
    th = _batch_tree(thresholds or Thresholds(), n_points, dtype)
    if B > n_points:
        pad = np.zeros(B - n_points, dtype=int)  # copies of trajectory 0, dropped at the end
        sel = np.concatenate([np.arange(n_points), pad])
        y0, p, g, th, loop = _take_lanes((y0, p, g, th, loop), sel)
    static = (model, controller, tableau, dt, records)
    carry = _init(model, controller, dt, records, y0, p, g, th, jnp.int32(n_points), loop)
    if not early_exit:
        return _finish(_advance_all(*static, n_steps, p, g, th, carry), records, n_points)

    trees = (p, g, th, carry)
    index = np.arange(B)  # original lane of each slot of the current (packed) batch
    n_blocks = B // width
    min_blocks = -(-(min_bucket or 1) // width)
    n = 0
    while n < n_steps:
        n_stop = min(n + segment_steps, n_steps)
        p, g, th, carry = trees
        carry = _advance(*static, width, p, g, th, carry, jnp.int32(n), jnp.int32(n_stop),
                         jnp.int32(n_blocks), unroll=steps_per_iteration)  # fmt: skip
        trees = (p, g, th, carry)
        n = n_stop
        active = np.asarray(carry.core.active)
        n_active = int(active.sum())
        if n_active == 0:
            break
        need = max(-(-n_active // width), min(min_blocks, n_blocks))
        if need < n_blocks:  # pack: the active lanes first, in order, then the decided ones
            sel = np.concatenate([np.flatnonzero(active), np.flatnonzero(~active)])
            trees = _take_lanes(trees, sel)
            index = index[sel]
            n_blocks = need
    order = np.argsort(index)  # slot of each original lane
    c = trees[3]  # the verdicts and metrics back in lane order (the loop's memory is done)
    core, values = jax.tree_util.tree_map(lambda v: np.asarray(v)[..., order], (c.core, c.metrics))
    return _finish(_Carry(core, values), records, n_points)


def _loop_inputs(model: Model, observer_params, realism: Realism | None, B: int, dtype):
    """The _Loop as the jitted loop takes it: the observer's rig 0-d or (B,) like the
    parameters (``_batch_tree``), the stages' floats (B,), update_every int32 and the noise
    key uint32 0-d or (B,); None for the ideal loop (no observer rig, no stage on), which then
    runs the ideal code path."""
    realism = realism or Realism()
    if observer_params is None and not realism.active:
        return None
    pc = None if observer_params is None else _batch_tree(observer_params, B, dtype)
    realism.check()
    if realism.sensing and model.state_names != ANGLES:
        raise ValueError(
            f"model {model.name!r}: the sensor stages (encoder_step, noise_std) measure the "
            f"angles, which its state {model.state_names} does not hold"
        )

    def lanes(v, kind):
        v = jnp.asarray(v, kind)
        return v if v.ndim == 0 else jnp.broadcast_to(v, (B,))

    # the stages' float settings always per lane: XLA contracts a product into an FMA or not
    # depending on the fused program, which a 0-d and a (B,) operand compile differently, so a
    # setting swept per lane (a grid dimension) computes bit for bit what the same uniform
    # setting computes only if both are (B,); they enter once per step (the coil's rate once
    # per RK stage), a negligible cost
    floats = jax.tree_util.tree_map(
        lambda v: jnp.broadcast_to(jnp.asarray(v, dtype), (B,)),
        realism._replace(update_every=None, noise_key=None),
    )
    every = None if realism.update_every is None else lanes(realism.update_every, jnp.int32)
    key = None
    if realism.noise_key is not None:
        key = NoiseKey(*(lanes(k, jnp.uint32) for k in realism.noise_key))
    return _Loop(pc, floats._replace(update_every=every, noise_key=key))


@partial(jax.jit, static_argnames=("model", "controller", "tableau", "dt", "save_every", "n_saves"))
def _trajectory(model, controller, tableau, dt, save_every, n_saves, y0, p, g):
    dtype = y0.dtype

    def inner(k, carry):
        n, y = carry
        t = jnp.asarray(n, dtype) * dt
        return n + 1, _rk_step(model, controller, tableau, p, g, t, y, dt)

    def outer(carry, _):
        carry = jax.lax.fori_loop(0, save_every, inner, carry)
        return carry, _stacked(carry[1])

    _, ys = jax.lax.scan(outer, (jnp.int32(0), _internal(model, y0)), None, length=n_saves)
    return jnp.concatenate([y0[None], ys], axis=0)


def integrate_trajectory(
    model: Model,
    controller: Controller,
    y0,
    params: ModelParams,
    gains: Mapping[str, ArrayLike],
    *,
    dt: float,
    t_end: float,
    save_dt: float,
    tableau: ButcherTableau = RK4,
) -> tuple[np.ndarray, np.ndarray]:
    """integrate_trajectory(model, controller, y0, params, gains, *, dt, t_end, save_dt)
    -> (t, y): one trajectory saved every save_dt.

    Parameters
    ----------
    y0 : array, shape (n_state,)
        Initial state.
    params, gains
        As for ``integrate_metrics`` (0-d values).
    dt, t_end, save_dt : float
        Step, horizon and saving interval, s; t_end a whole number of save_dt, save_dt of dt.
    tableau : ButcherTableau
        Default ``RK4``; the same steps as ``integrate_metrics``, never stopped early.

    Returns
    -------
    t : numpy.ndarray, shape (T,)
        Times, s, T = t_end/save_dt + 1.
    y : numpy.ndarray, shape (T, n_state)
        The states.

    Raises
    ------
    ValueError
        t_end, save_dt not whole numbers of steps.
    PrecisionError
        float64 asked for while JAX float64 is off.
    """
    y0 = jnp.asarray(y0, _input_dtype(y0))
    n_steps = n_steps_for(dt, t_end)
    save_every = n_steps_for(dt, save_dt)
    if n_steps % save_every:
        raise ValueError(f"t_end = {t_end} must be a whole multiple of save_dt = {save_dt}")
    n_saves = n_steps // save_every
    g = controller.limit(controller.gains_of(gains))  # as integrate_metrics' ideal loop
    ys = _trajectory(model, controller, tableau, dt, save_every, n_saves, y0, params, g)
    t = np.arange(n_saves + 1) * (save_every * dt)
    return t, np.asarray(ys)


#: thresholds that never stop a trajectory (a saved trajectory runs to t_end)
_NEVER_STOP = Thresholds(s_reach=2.0, s_hold=-2.0, e_floor=0.0, phi_max=math.inf, p_singular=2.0)


@partial(jax.jit, static_argnames=("model", "controller", "tableau", "dt", "save_every", "n_saves"))
def _loop_trajectory(model, controller, tableau, dt, save_every, n_saves, y0, p, g, th, loop):
    """A batch of one trajectory of the realistic loop, never stopped: (states, currents)
    at every save, the currents being the ones the plant carries there."""

    def inner(n, c):
        return _step(model, controller, tableau, dt, (), p, g, th, n, c)

    def outer(state, _):
        k, c = state
        c = jax.lax.fori_loop(k * save_every, (k + 1) * save_every, inner, c)
        core = c.core
        return (k + 1, c), (_stacked(core.y)[:, 0], jnp.stack([core.i1[0], core.i2[0]]))

    c = _init(model, controller, dt, (), y0[:, None], p, g, th, jnp.int32(1), loop)
    i0 = jnp.stack([c.core.i1[0], c.core.i2[0]])
    _, (ys, cs) = jax.lax.scan(outer, (jnp.int32(0), c), None, length=n_saves)
    return jnp.concatenate([y0[None], ys], axis=0), jnp.concatenate([i0[None], cs], axis=0)


def integrate_loop_trajectory(
    model: Model,
    controller: Controller,
    y0,
    params: ModelParams,
    gains: Mapping[str, ArrayLike],
    *,
    dt: float,
    t_end: float,
    save_dt: float,
    tableau: ButcherTableau = RK4,
    observer_params: ModelParams | None = None,
    realism: Realism | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """integrate_loop_trajectory(model, controller, y0, params, gains, *, dt, t_end, save_dt,
    observer_params=None, realism=None) -> (t, y, currents): one trajectory of the loop of
    ``integrate_metrics`` (an observer's rig, sensor and actuator stages), never stopped.

    Returns
    -------
    t : numpy.ndarray, shape (T,)
        Times, s.
    y : numpy.ndarray, shape (T, n_state)
        The plant's states.
    currents : numpy.ndarray, shape (T, 2)
        The coil currents the plant carries at each save (A): the held command, the coil
        state or the law's output there.

    Raises
    ------
    ValueError
        As for ``integrate_trajectory`` and ``integrate_metrics``.
    """
    dtype = _input_dtype(y0)
    y0 = jnp.asarray(y0, dtype)
    n_steps = n_steps_for(dt, t_end)
    save_every = n_steps_for(dt, save_dt)
    if n_steps % save_every:
        raise ValueError(f"t_end = {t_end} must be a whole multiple of save_dt = {save_dt}")
    p = _batch_tree(params, 1, dtype)
    loop = _loop_inputs(model, observer_params, realism, 1, dtype)
    g = controller.limit(controller.gains_of(gains))
    g = _batch_tree(g, 1, dtype)
    th = _batch_tree(_NEVER_STOP, 1, dtype)
    ys, cs = _loop_trajectory(
        model, controller, tableau, dt, save_every, n_steps // save_every, y0, p, g, th, loop
    )
    t = np.arange(n_steps // save_every + 1) * (save_every * dt)
    return t, np.asarray(ys), np.asarray(cs)


@partial(jax.jit, static_argnames=("model", "controller"))
def _series(model, controller, t, y, params, g, currents=None) -> dict[str, jax.Array]:
    ys = y.T
    E, P, Q = model.observe(ys, params)
    if currents is None:
        i1, i2 = controller.currents(t, E, P, Q, g, params)
    else:
        i1, i2 = currents[:, 0], currents[:, 1]
    i1, i2 = jnp.broadcast_to(i1, t.shape), jnp.broadcast_to(i2, t.shape)
    angles = model.series(t, ys, params, i1, i2)
    return {
        **{k: angles[k] for k in ("phi1", "v1", "phi2", "v2")},
        "E": E,
        "P": P,
        "Q": Q,
        "Delta": angles["Delta"],
        "i1": i1,
        "i2": i2,
    }


def trajectory_series(
    model: Model,
    controller: Controller,
    t,
    y,
    params: ModelParams,
    gains: Mapping[str, ArrayLike],
    currents=None,
) -> dict[str, np.ndarray]:
    """trajectory_series(model, controller, t, y, params, gains, currents=None) -> the
    observables of a saved trajectory, in one compiled call.

    Parameters
    ----------
    t : array, shape (T,)
        Times, s.
    y : array, shape (T, n_state)
        States (``integrate_trajectory``'s output).
    currents : array, shape (T, 2), optional
        The currents the plant carried (``integrate_loop_trajectory``'s); default: the law
        on the plant's observation.

    Returns
    -------
    dict of str to numpy.ndarray, each of shape (T,)
        phi1, v1, phi2, v2 (rad, rad/s; ``Model.series``: reconstructed for the averaged
        forms), E (rad^2/s^2), P, Q (unitless, the model's observation (9), (13)), Delta
        (rad), i1, i2 (A, the law on that observation, or ``currents``).
    """
    cur = None if currents is None else jnp.asarray(currents)
    g = controller.limit(controller.gains_of(gains))
    out = _series(model, controller, jnp.asarray(t), jnp.asarray(y), params, g, cur)
    return {k: np.asarray(v) for k, v in out.items()}
