"""Batched fixed-step integration that streams the success metrics (SPEC section 3), and one
saved trajectory.

A batch is a state array of shape (n_state, B) plus inputs broadcastable to (B,). Every
trajectory advances on the same time grid t_n = n dt; a trajectory whose verdict is decided
(energy floor, hold lost, a status code) is frozen and costs no further work once the batch is
compacted (``Schedule.early_exit``). No trajectory is stored. The per-step arithmetic of a
trajectory never looks at any other trajectory (``kernels._loop``), so its metrics are
independent of the batch it shares and of how that batch is compacted.

The compiled programs (``_init``, ``_advance``, ``_advance_all``, ``_take_lanes``,
``_trajectory``, ``_loop_trajectory``) take the spec's ``Program`` as their static argument
and the step dt as a runtime one (``Spec.step``): one program per model, law, tableau and
metric records (and chunk width), whatever the step, rig, gains, thresholds or horizon (a
multi-fidelity sweep's steps share it).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ._loop import (
    Carry,
    batch_tree,
    closed_loop_rk,
    init_carry,
    internal,
    loop_inputs,
    stacked,
    step,
)
from ._metrics import Metric, Outcome
from ._setup import check_dtype
from ._spec import (
    BLOCK_LANES,
    MIN_SEGMENT_STEPS,
    MIN_WIDTH,
    SEGMENT_TIME,
    Inputs,
    Kick,
    Loop,
    Program,
    SaveAt,
    Schedule,
    Spec,
    Thresholds,
    Trajectory,
    n_steps_for,
)

__all__ = ["integrate_metrics", "integrate_trajectory", "trajectory_series"]


def _stepped(prog: Program, dt) -> Program:
    """The program with its runtime step (a traced scalar) in place of the static None."""
    return prog._replace(dt=dt)


@partial(jax.jit, static_argnames=("prog",))
def _init(prog: Program, dt, y0, inputs: Inputs, n_valid, loop: Loop | None = None) -> Carry:
    """The carry at t = 0; lanes from n_valid on (padding) start inactive; ``loop`` (a
    batched Loop, or None for the ideal loop) rides in it."""
    prog = _stepped(prog, dt)
    c = init_carry(prog, internal(prog.model, y0), inputs, loop)
    active = c.core.active & (jnp.arange(c.core.active.shape[-1]) < n_valid)
    return c._replace(core=c.core._replace(active=active))


def _lanes(tree, start, width: int):
    """The lanes start..start+width-1 (last axis) of every leaf; 0-d leaves are shared."""
    return jax.tree_util.tree_map(
        lambda v: v if v.ndim == 0 else jax.lax.dynamic_slice_in_dim(v, start, width, v.ndim - 1),
        tree,
    )


@partial(jax.jit, static_argnames=("prog", "block"), donate_argnames=("carry",))
def _advance(prog: Program, block: tuple[int, int], dt, inputs: Inputs, carry: Carry, window):
    """Steps n_start..n_stop-1 of the first n_blocks blocks, ``window`` = (n_start, n_stop,
    n_blocks), block by block; ``block`` = (width, unroll): ``width`` lanes per block,
    ``unroll`` steps per loop iteration. A block leaves the loop as soon as none of its
    trajectories is active. One program for every n_blocks: compaction never compiles a new
    shape."""
    width, unroll = block
    n_start, n_stop, n_blocks = window
    prog = _stepped(prog, dt)

    def run_block(b, carry):
        start = b * width
        ib, cb = _lanes((inputs, carry), start, width)

        def cond(state):
            n, c = state
            return (n < n_stop) & jnp.any(c.core.active)

        def body(state):
            n, c = state
            c = step(prog, ib, n, c)
            for k in range(1, unroll):  # steps past n_stop: every lane inactive for them
                inside = n + k < n_stop
                active = c.core.active
                c = c._replace(core=c.core._replace(active=active & inside))
                c = step(prog, ib, n + k, c)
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

    return jax.lax.fori_loop(0, n_blocks, run_block, carry)


@partial(jax.jit, static_argnames=("prog", "n_steps"))
def _advance_all(prog: Program, n_steps: int, dt, inputs: Inputs, carry: Carry) -> Carry:
    """All n_steps steps for every trajectory, no early exit (the reference path)."""
    prog = _stepped(prog, dt)

    def body(n, c):
        return step(prog, inputs, n, c)

    return jax.lax.fori_loop(0, n_steps, body, carry)


def _finish(c: Carry, metrics: tuple[Metric, ...], n_points: int) -> dict[str, np.ndarray]:
    """The metrics of the first n_points trajectories from the final carry (numpy)."""
    c = jax.tree_util.tree_map(lambda v: np.asarray(v)[..., :n_points], (c.core, c.metrics))
    core = c[0]
    outcome = Outcome(core.status, core.reached, core.lost, core.E_end, core.P_end, core.E0)
    values = iter(c[1])
    return {m.name: m.result(next(values) if m.carried else None, outcome) for m in metrics}


@jax.jit
def _take_lanes(tree, sel):
    """tree with its lanes (last axis) picked by ``sel``; 0-d leaves are shared by all lanes.

    One compiled gather for the whole tree: indexing each leaf eagerly costs a dispatch per
    leaf, which for the averaged model's short chunks dominated the run time.
    """
    return jax.tree_util.tree_map(
        lambda v: v if v.ndim == 0 else jnp.take(v, sel, axis=-1, mode="clip"), tree
    )


def kick_lanes(model, kick: Kick | None, B: int, dtype) -> Kick | None:
    """The Kick as the compiled loop takes it: step int32 (B,), du of the dtype (4, B);
    a model without ``Model.kick`` refuses one (ValueError)."""
    if kick is None:
        return None
    if model.kick is None:
        raise ValueError(f"model {model.name!r} takes no kick (its record has no kick function)")
    du = jnp.asarray(kick.du, dtype)
    if du.shape[:1] != (4,):
        raise ValueError(f"kick.du must have shape (4,) or (4, B), got {du.shape}")
    step_ = jnp.broadcast_to(jnp.asarray(kick.step, jnp.int32), (B,))
    return Kick(step_, jnp.broadcast_to(du.reshape(4, -1), (4, B)))


def _block_width(schedule: Schedule, B: int) -> int:
    """The lanes of one block of the early-exit loop (checked)."""
    width = schedule.block_lanes or min(BLOCK_LANES, 1 << (B - 1).bit_length())
    if width < MIN_WIDTH:
        raise ValueError(f"block_lanes = {width} must be at least {MIN_WIDTH}")
    unroll = schedule.steps_per_iteration
    if not (isinstance(unroll, int) and unroll >= 1):
        raise ValueError(f"steps_per_iteration = {unroll!r} must be a whole number >= 1")
    return width


def integrate_metrics(
    spec: Spec,
    y0,
    inputs: Inputs,
    *,
    schedule: Schedule | None = None,
    loop: Loop | None = None,
) -> dict[str, np.ndarray]:
    """integrate_metrics(spec, y0, inputs, *, schedule=None, loop=None) -> the metrics of
    every trajectory of a batch, streamed over t_n = n dt up to spec.t_end.

    Each step is one explicit RK step (``spec.tableau``) of the closed loop dy/dt =
    rhs(t, y, params, i(t, observe(y))), eq. (6) or (17), then the verdict of SPEC section 3.

    Parameters
    ----------
    spec : Spec
        Model, controller, dt, t_end, tableau, metric records and dtype.
    y0 : array, shape (n_state, B)
        Initial states, converted to ``spec.dtype``.
    inputs : Inputs
        Rig, gains and thresholds, fields 0-d (uniform) or broadcastable to (B,); a kick
        (``Kick``: step (B,), du (4, B)) replaces the state at its step by the kicked one.
    schedule : Schedule, optional
        How the steps run (early exit, segments, blocks); default ``Schedule()``; never
        changes a value.
    loop : Loop, optional
        The realistic loop (an observer's rig, sensor and actuator stages); None or an ideal
        Loop: the ideal loop.

    Returns
    -------
    dict of str to numpy.ndarray
        One array of shape (B,) per metric, in record order, of the record's dtype (floats in
        the computation's dtype).

    Raises
    ------
    ValueError
        y0 of the wrong shape, unknown gains, a bad schedule, a realism stage missing what
        it needs or a sensor stage on a model whose state is not the angles.
    PrecisionError
        float64 asked for while JAX float64 is off (call ``kernels.configure_jax()``).
    """
    schedule = schedule or Schedule()
    model, controller, dt = spec.model, spec.controller, spec.dt
    dtype = check_dtype(spec.dtype)
    y0 = jnp.asarray(y0, dtype)
    if y0.ndim != 2 or y0.shape[0] != model.n_state:
        raise ValueError(f"y0 must have shape ({model.n_state}, B), got {y0.shape}")
    records = spec.metrics
    n_points = y0.shape[1]
    n_steps = spec.n_steps
    segment_steps = schedule.segment_steps
    if segment_steps is None:
        segment_steps = max(MIN_SEGMENT_STEPS, round(SEGMENT_TIME / dt))
    # XLA compiles batches narrower than a few lanes differently (bitwise different results);
    # padding to MIN_WIDTH keeps every trajectory on the same code path whatever its batch,
    # and the early-exit loop pads to whole blocks (all of one width: one code path)
    B = max(n_points, MIN_WIDTH)
    if schedule.early_exit:
        width = _block_width(schedule, B)
        B = -(-B // width) * width
    p = batch_tree(inputs.params, n_points, dtype)
    lp = loop_inputs(model, loop, n_points, dtype)
    g = controller.limit(controller.gains_of(inputs.gains))
    g = batch_tree(g, n_points, dtype)
    th = batch_tree(inputs.thresholds or Thresholds(), n_points, dtype)
    s0 = None
    if inputs.s0 is not None:
        s0 = jnp.broadcast_to(jnp.asarray(inputs.s0, dtype), (n_points,))
    lanes = Inputs(p, g, th, kick_lanes(model, inputs.kick, n_points, dtype), s0)
    if B > n_points:
        pad = np.zeros(B - n_points, dtype=int)  # copies of trajectory 0, dropped at the end
        sel = np.concatenate([np.arange(n_points), pad])
        y0, lanes, lp = _take_lanes((y0, lanes, lp), sel)
    prog, dt = spec.program, spec.step(dtype)
    carry = _init(prog, dt, y0, lanes, jnp.int32(n_points), lp)
    lanes = lanes._replace(s0=None)  # read at t = 0 only: the steps' programs do not take it
    if not schedule.early_exit:
        return _finish(_advance_all(prog, n_steps, dt, lanes, carry), records, n_points)

    block = (width, schedule.steps_per_iteration)
    trees = (lanes, carry)
    index = np.arange(B)  # original lane of each slot of the current (packed) batch
    n_blocks = B // width
    min_blocks = -(-(schedule.min_bucket or 1) // width)
    n = 0
    while n < n_steps:
        n_stop = min(n + segment_steps, n_steps)
        lanes, carry = trees
        window = (jnp.int32(n), jnp.int32(n_stop), jnp.int32(n_blocks))
        carry = _advance(prog, block, dt, lanes, carry, window)
        trees = (lanes, carry)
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
    c = trees[1]  # the verdicts and metrics back in lane order (the loop's memory is done)
    core, values = jax.tree_util.tree_map(lambda v: np.asarray(v)[..., order], (c.core, c.metrics))
    return _finish(Carry(core, values), records, n_points)


# -- one saved trajectory ------------------------------------------------------------------


@partial(jax.jit, static_argnames=("prog", "saves"))
def _trajectory(prog: Program, saves: tuple[int, int], dt, y0, p, g):
    """The ideal loop from y0 (n_state,), the state after every save_every steps (``saves`` =
    (save_every, n_saves))."""
    save_every, n_saves = saves
    dtype = y0.dtype
    prog = _stepped(prog, dt)

    def inner(k, carry):
        n, y = carry
        t = jnp.asarray(n, dtype) * prog.dt
        return n + 1, closed_loop_rk(prog, p, g, t, y)

    def outer(carry, _):
        carry = jax.lax.fori_loop(0, save_every, inner, carry)
        return carry, stacked(carry[1])

    _, ys = jax.lax.scan(outer, (jnp.int32(0), internal(prog.model, y0)), None, length=n_saves)
    return jnp.concatenate([y0[None], ys], axis=0)


#: thresholds that never stop a trajectory (a saved trajectory runs to t_end)
_NEVER_STOP = Thresholds(s_reach=2.0, s_hold=-2.0, e_floor=0.0, phi_max=math.inf, p_singular=2.0)


@partial(jax.jit, static_argnames=("prog", "saves"))
def _loop_trajectory(prog: Program, saves: tuple[int, int], dt, y0, inputs: Inputs, loop):
    """A batch of one trajectory of the realistic loop, never stopped: (states, currents)
    at every save (``saves`` = (save_every, n_saves)), the currents being the ones the plant
    carries there."""
    save_every, n_saves = saves
    static, prog = prog, _stepped(prog, dt)  # _init takes the static one

    def inner(n, c):
        return step(prog, inputs, n, c)

    def outer(state, _):
        k, c = state
        c = jax.lax.fori_loop(k * save_every, (k + 1) * save_every, inner, c)
        core = c.core
        return (k + 1, c), (stacked(core.y)[:, 0], jnp.stack([core.i1[0], core.i2[0]]))

    c = _init(static, dt, y0[:, None], inputs, jnp.int32(1), loop)
    i0 = jnp.stack([c.core.i1[0], c.core.i2[0]])
    _, (ys, cs) = jax.lax.scan(outer, (jnp.int32(0), c), None, length=n_saves)
    return jnp.concatenate([y0[None], ys], axis=0), jnp.concatenate([i0[None], cs], axis=0)


@partial(jax.jit, static_argnames=("prog",))
def _law_currents(prog: Program, t, y, p, g):
    """The law's currents (T, 2) on the saved states y (T, n_state) at the times t."""
    i1, i2 = prog.controller.currents(t, prog.model.observe(y.T, p), g, p)
    return jnp.stack([jnp.broadcast_to(i1, t.shape), jnp.broadcast_to(i2, t.shape)], axis=1)


def integrate_trajectory(
    spec: Spec,
    y0,
    inputs: Inputs,
    *,
    save: SaveAt,
    loop: Loop | None = None,
) -> Trajectory:
    """integrate_trajectory(spec, y0, inputs, *, save, loop=None) -> Trajectory(t, y,
    currents): one trajectory of the closed loop, saved every save.dt, never stopped early.

    The same steps as ``integrate_metrics`` (``spec.tableau``, dt), to t_end.

    Parameters
    ----------
    spec : Spec
        Its metric records are not used.
    y0 : array, shape (n_state,)
        Initial state, converted to ``spec.dtype``.
    inputs : Inputs
        Rig and gains (0-d values); the thresholds are not used.
    save : SaveAt
        The saving interval; whether to return the currents of the ideal loop.
    loop : Loop, optional
        The realistic loop (an observer's rig, sensor and actuator stages); the trajectory
        then holds the currents the plant carried. None or an ideal Loop: the ideal loop.
        With ``inputs.kick``, the step of ``integrate_metrics`` runs it (the currents the
        plant carried are returned).

    Returns
    -------
    Trajectory
        t (T,) in s, T = t_end / save.dt + 1; y (T, n_state); currents (T, 2) in A, or None
        for the ideal loop unless ``save.currents``.

    Raises
    ------
    ValueError
        save.dt not a whole number of steps or t_end not a whole number of save.dt; as for
        ``integrate_metrics``.
    PrecisionError
        float64 asked for while JAX float64 is off.
    """
    dtype = check_dtype(spec.dtype)
    y0 = jnp.asarray(y0, dtype)
    n_steps = spec.n_steps
    save_every = n_steps_for(spec.dt, save.dt)
    if n_steps % save_every:
        raise ValueError(f"t_end = {spec.t_end} must be a whole multiple of save_dt = {save.dt}")
    n_saves = n_steps // save_every
    t = np.arange(n_saves + 1) * (save_every * spec.dt)
    controller = spec.controller
    g = controller.limit(controller.gains_of(inputs.gains))  # as integrate_metrics' loop
    prog, dt = spec.program._replace(metrics=()), spec.step(dtype)
    lp = loop_inputs(spec.model, loop, 1, dtype)
    if lp is None and inputs.kick is None:
        ys = np.asarray(_trajectory(prog, (save_every, n_saves), dt, y0, inputs.params, g))
        currents = None
        if save.currents:
            currents = np.asarray(_law_currents(prog, jnp.asarray(t), ys, inputs.params, g))
        return Trajectory(t, ys, currents)
    p = batch_tree(inputs.params, 1, dtype)
    g = batch_tree(g, 1, dtype)
    th = batch_tree(_NEVER_STOP, 1, dtype)
    kick = kick_lanes(spec.model, inputs.kick, 1, dtype)
    ys, cs = _loop_trajectory(prog, (save_every, n_saves), dt, y0, Inputs(p, g, th, kick), lp)
    return Trajectory(t, np.asarray(ys), np.asarray(cs))


@partial(jax.jit, static_argnames=("prog",))
def _series(prog: Program, t, y, params, g, currents=None) -> dict[str, jax.Array]:
    ys = y.T
    E, P, Q = prog.model.observe(ys, params)
    if currents is None:
        i1, i2 = prog.controller.currents(t, (E, P, Q), g, params)
    else:
        i1, i2 = currents[:, 0], currents[:, 1]
    i1, i2 = jnp.broadcast_to(i1, t.shape), jnp.broadcast_to(i2, t.shape)
    angles = prog.model.series(t, ys, params, i1, i2)
    return {
        **{k: angles[k] for k in ("phi1", "v1", "phi2", "v2")},
        "E": E,
        "P": P,
        "Q": Q,
        "Delta": angles["Delta"],
        "i1": i1,
        "i2": i2,
    }


def trajectory_series(spec: Spec, trajectory: Trajectory, inputs: Inputs) -> dict[str, np.ndarray]:
    """trajectory_series(spec, trajectory, inputs) -> the observables of a saved trajectory,
    in one compiled call.

    Parameters
    ----------
    spec : Spec
        Its model and controller.
    trajectory : Trajectory
        ``integrate_trajectory``'s output: t (T,), y (T, n_state) and, if it holds them, the
        currents the plant carried (used as they are).
    inputs : Inputs
        The rig and gains it was integrated with.

    Returns
    -------
    dict of str to numpy.ndarray, each of shape (T,)
        phi1, v1, phi2, v2 (rad, rad/s; ``Model.series``: reconstructed for the averaged
        forms), E (rad^2/s^2), P, Q (unitless, the model's observation (9), (13)), Delta
        (rad), i1, i2 (A, the trajectory's currents, else the law on that observation).
    """
    currents = trajectory.currents
    cur = None if currents is None else jnp.asarray(currents)
    controller = spec.controller
    g = controller.limit(controller.gains_of(inputs.gains))
    prog = spec.program._replace(metrics=())
    t, y = jnp.asarray(trajectory.t), jnp.asarray(trajectory.y)
    out = _series(prog, t, y, inputs.params, g, cur)
    return {k: np.asarray(v) for k, v in out.items()}
