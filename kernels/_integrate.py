"""Batched fixed-step integration that streams the success metrics (SPEC section 3).

A batch is a state array of shape (n_state, B) plus parameters and gains broadcastable to (B,).
Every trajectory advances on the same time grid t_n = n dt; a trajectory whose verdict is
decided (energy floor, hold lost, a status code) is frozen and costs no further work once the
batch is compacted (``integrate_metrics`` with ``early_exit=True``). No trajectory is stored.
The per-step arithmetic of a trajectory never looks at any other trajectory, so its metrics
are independent of the batch it shares and of how that batch is compacted.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._control import Controller, Gains
from ._models import Model
from ._names import Status
from ._params import ModelParams
from ._rk import RK4, rk_step


class Thresholds(NamedTuple):
    """Success and validity thresholds (SPEC section 3); floats or batch arrays."""

    s_reach: float = 0.9
    s_hold: float = 0.5
    e_floor: float = 0.01
    phi_max: float = 1.2
    p_singular: float = 0.999


#: simulated time (s) between two compactions of the batch (integrate_metrics), but at least
#: MIN_SEGMENT_STEPS steps: a segment costs ~1 ms of dispatch and host sync, which the
#: averaged model's 0.1 s steps would otherwise pay every 5 steps (measured on the default
#: grid, 1 core: 85k points/s at 5 steps, 108k at 20, 79k at 200)
SEGMENT_TIME = 0.5
MIN_SEGMENT_STEPS = 20
#: lane-steps below which a segment costs more in dispatch (and a compiled bucket shape) than
#: it computes: the batch is not compacted narrower than this over the segment's steps (full
#: model, 500-step segments: 64 lanes; averaged model, 20-step segments: 1024 lanes; measured
#: on the default grid, 2-core Xeon, averaged: a cold sweep 12.2 -> 8.4 s, warm 6.3 -> 4.8 s)
MIN_SEGMENT_WORK = 16384

#: narrowest batch the kernels run (see integrate_metrics)
MIN_WIDTH = 8


class _Carry(NamedTuple):
    y: jax.Array
    active: jax.Array
    status: jax.Array
    reached: jax.Array
    lost: jax.Array
    t_reach: jax.Array
    E_reach: jax.Array
    P_min: jax.Array
    P_max: jax.Array
    P_end: jax.Array
    E_end: jax.Array
    i_peak: jax.Array
    coil_energy: jax.Array
    t_stop: jax.Array
    E0: jax.Array
    i1: jax.Array  # currents at the carried state: stage 1 of the next step reuses them
    i2: jax.Array


def closed_loop(model: Model, controller: Controller, p: ModelParams, g: Gains, rows=False):
    """f(t, y): the model's vector field with the currents of the controller, eq. (6)/(17).

    ``rows=True`` (models with ``rhs_rows``): y and f(t, y) are tuples of rows.
    """
    rhs = model.rhs_rows if rows else model.rhs

    def f(t, y):
        E, P, Q = model.observe(y, p)
        i1, i2 = controller.currents(t, E, P, Q, g)
        return rhs(t, y, p, i1, i2)

    return f


def _rk4_step(model, controller, p, g, t, y, dt, currents=None):
    """One RK4 step of the closed loop on the model's internal state (see ``_internal``).

    ``currents``: (i1, i2) already known at (t, y); stage 1 then skips the observation.
    """
    rows = model.rhs_rows is not None
    f = closed_loop(model, controller, p, g, rows=rows)
    k1 = None
    if currents is not None:
        k1 = (model.rhs_rows if rows else model.rhs)(t, y, p, *currents)
    return rk_step(f, t, y, dt, RK4, k1=k1)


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


def _init_carry(model, controller, y0, p, g, th) -> _Carry:
    E, P, Q = model.observe(y0, p)
    i1, i2 = controller.currents(0.0, E, P, Q, g)
    s = controller.sign * P
    finite = _all_finite(y0) & jnp.isfinite(E) & jnp.isfinite(P) & (E > 0)
    valid = model.amplitude(y0, p) <= th.phi_max
    singular = (jnp.abs(P) >= th.p_singular) if model.singular else jnp.zeros_like(finite)
    status = jnp.where(
        ~finite, Status.NONFINITE, jnp.where(~valid, Status.INVALID, jnp.where(singular, 3, 0))
    ).astype(jnp.int32)
    reached = finite & valid & (s >= th.s_reach)
    nan = jnp.full_like(E, jnp.nan)
    zero = jnp.zeros_like(E)
    # currents of a law that ignores the state (none, open loop) may be 0-d: widen to (B,)
    i1, i2 = i1 + zero, i2 + zero
    return _Carry(
        y=y0,
        active=status == 0,
        status=status,
        reached=reached,
        lost=jnp.zeros_like(reached),
        t_reach=jnp.where(reached, zero, nan),
        E_reach=jnp.where(reached, zero + 1.0, nan),
        P_min=P,
        P_max=P,
        P_end=P,
        E_end=E,
        i_peak=jnp.maximum(jnp.abs(i1), jnp.abs(i2)),
        coil_energy=zero,
        t_stop=zero,
        E0=E,
        i1=i1,
        i2=i2,
    )


def _step(model: Model, controller: Controller, dt: float, p, g, th, n, c: _Carry) -> _Carry:
    """Advance every trajectory of the batch by one RK4 step and update its metrics."""
    t = jnp.asarray(n, c.E0.dtype) * dt
    y_new = _rk4_step(model, controller, p, g, t, c.y, dt, currents=(c.i1, c.i2))
    t_new = t + dt
    E, P, Q = model.observe(y_new, p)
    i1, i2 = controller.currents(t_new, E, P, Q, g)
    s = controller.sign * P
    finite = _all_finite(y_new) & jnp.isfinite(E) & jnp.isfinite(P)
    valid = model.amplitude(y_new, p) <= th.phi_max
    take = c.active & finite & valid
    if model.singular:
        singular = take & (jnp.abs(P) >= th.p_singular)
    else:
        singular = jnp.zeros_like(take)
    # P_end, E_end and (i1, i2) of the carry belong to the last step taken (time t)
    s_prev = controller.sign * c.P_end
    new_reach = take & ~c.reached & (s >= th.s_reach)
    frac = jnp.clip((th.s_reach - s_prev) / (s - s_prev), 0.0, 1.0)
    t_reach = jnp.where(new_reach, t + frac * dt, c.t_reach)
    E_reach = jnp.where(new_reach, (c.E_end + frac * (E - c.E_end)) / c.E0, c.E_reach)
    reached = c.reached | new_reach
    lost_now = take & reached & (s < th.s_hold)
    I2 = i1 * i1 + i2 * i2
    floor = take & (E < th.e_floor * c.E0)
    status = jnp.where(
        c.active & ~finite,
        Status.NONFINITE,
        jnp.where(
            c.active & ~valid, Status.INVALID, jnp.where(singular, Status.SINGULAR, c.status)
        ),
    ).astype(c.status.dtype)
    stop = ~take | floor | lost_now | singular
    return _Carry(
        y=_select(take, y_new, c.y),
        active=c.active & ~stop,
        status=status,
        reached=reached,
        lost=c.lost | lost_now,
        t_reach=t_reach,
        E_reach=E_reach,
        P_min=jnp.where(take, jnp.minimum(c.P_min, P), c.P_min),
        P_max=jnp.where(take, jnp.maximum(c.P_max, P), c.P_max),
        P_end=jnp.where(take, P, c.P_end),
        E_end=jnp.where(take, E, c.E_end),
        i_peak=jnp.where(
            take, jnp.maximum(c.i_peak, jnp.maximum(jnp.abs(i1), jnp.abs(i2))), c.i_peak
        ),
        coil_energy=jnp.where(
            take,
            c.coil_energy + (0.5 * dt) * p.R * (c.i1 * c.i1 + c.i2 * c.i2 + I2),
            c.coil_energy,
        ),
        t_stop=jnp.where(take, t_new, c.t_stop),
        E0=c.E0,
        i1=jnp.where(take, i1, c.i1),
        i2=jnp.where(take, i2, c.i2),
    )


@partial(jax.jit, static_argnames=("model", "controller", "dt"))
def _init(model, controller, dt, y0, p, g, th):
    return _init_carry(model, controller, _internal(model, y0), p, g, th)


@partial(jax.jit, static_argnames=("model", "controller", "dt"), donate_argnums=(6,))
def _advance(model, controller, dt, p, g, th, carry, n_start, n_stop):
    """Steps n_start..n_stop-1, leaving the loop as soon as no trajectory is active."""

    def cond(state):
        n, c = state
        return (n < n_stop) & jnp.any(c.active)

    def body(state):
        n, c = state
        return n + 1, _step(model, controller, dt, p, g, th, n, c)

    _, carry = jax.lax.while_loop(cond, body, (n_start, carry))
    return carry


@partial(jax.jit, static_argnames=("model", "controller", "dt", "n_steps"))
def _advance_all(model, controller, dt, n_steps, p, g, th, carry):
    """All n_steps steps for every trajectory, no early exit (the reference path)."""

    def body(n, c):
        return _step(model, controller, dt, p, g, th, n, c)

    return jax.lax.fori_loop(0, n_steps, body, carry)


def _finish(c: _Carry) -> dict[str, np.ndarray]:
    ok = (c.status == Status.OK) | (c.status == Status.SINGULAR)
    held = c.reached & ~c.lost & ok
    out = {
        "t_reach": c.t_reach,
        "held": held,
        "success": held,
        "E_reach": c.E_reach,
        "P_min": c.P_min,
        "P_max": c.P_max,
        "P_end": c.P_end,
        "E_end": c.E_end,
        "i_peak": c.i_peak,
        "coil_energy": c.coil_energy,
        "t_stop": c.t_stop,
        "status": c.status.astype(jnp.uint8),
    }
    return {k: np.asarray(v) for k, v in out.items()}


def n_steps_for(dt: float, t_end: float) -> int:
    """Number of RK steps to t_end; t_end must be a whole number of steps (to 1e-9)."""
    n = round(t_end / dt)
    if n < 1 or abs(n * dt - t_end) > 1e-9 * max(1.0, t_end):
        raise ValueError(f"t_end = {t_end} must be a positive whole multiple of dt = {dt}")
    return n


def _batch_tree(tree, B: int, dtype):
    """Leaves as arrays of ``dtype``: per-trajectory leaves broadcast to (B,), uniform
    (0-d) leaves kept 0-d, so the step multiplies by one scalar instead of streaming a
    (B,) array per parameter and stage (measured +30-45 % on the full model)."""

    def leaf(v):
        v = jnp.asarray(v, dtype)
        return v if v.ndim == 0 else jnp.broadcast_to(v, (B,))

    return jax.tree_util.tree_map(leaf, tree)


@jax.jit
def _take_lanes(tree, sel):
    """tree with its lanes (last axis) picked by ``sel``; 0-d leaves are shared by all lanes.

    One compiled gather for the whole tree: indexing each leaf eagerly cost ~0.6 ms per leaf,
    which for the averaged model's short chunks was half of the run time.
    """
    return jax.tree_util.tree_map(
        lambda v: v if v.ndim == 0 else jnp.take(v, sel, axis=-1, mode="clip"), tree
    )


def integrate_metrics(
    model: Model,
    controller: Controller,
    y0,
    params: ModelParams,
    gains: Gains,
    *,
    dt: float,
    t_end: float,
    thresholds: Thresholds | None = None,
    early_exit: bool = True,
    segment_steps: int | None = None,
    min_bucket: int | None = None,
) -> dict[str, np.ndarray]:
    """integrate_metrics(model, controller, y0, params, gains, *, dt, t_end, ...) -> metrics.

    y0: (n_state, B) initial states; params, gains, thresholds: fields broadcastable to (B,).
    Returns a dict of numpy arrays of shape (B,) named as METRIC_NAMES. With
    ``early_exit`` the batch is advanced in segments of ``segment_steps`` steps (default: the
    steps of SEGMENT_TIME = 0.5 s, at least MIN_SEGMENT_STEPS), each leaving as soon as no
    trajectory is active, and compacted to the still-active trajectories (padded to a power
    of two, at least ``min_bucket``, default MIN_SEGMENT_WORK / segment_steps) whenever
    they fill half of it or less.
    """
    y0 = jnp.asarray(y0)
    dtype = y0.dtype
    if y0.ndim != 2 or y0.shape[0] != model.n_state:
        raise ValueError(f"y0 must have shape ({model.n_state}, B), got {y0.shape}")
    n_points = y0.shape[1]
    # XLA compiles batches narrower than a few lanes differently (bitwise different results);
    # padding to MIN_WIDTH keeps every trajectory on the same code path whatever its batch.
    B = max(n_points, MIN_WIDTH)
    n_steps = n_steps_for(dt, t_end)
    if segment_steps is None:
        segment_steps = max(MIN_SEGMENT_STEPS, round(SEGMENT_TIME / dt))
    if min_bucket is None:  # a bucket's segment does at least MIN_SEGMENT_WORK lane-steps
        min_bucket = 1 << max(0, math.ceil(MIN_SEGMENT_WORK / segment_steps) - 1).bit_length()
    p = _batch_tree(params, n_points, dtype)
    g = _batch_tree(gains, n_points, dtype)
    th = _batch_tree(thresholds or Thresholds(), n_points, dtype)
    if B > n_points:
        pad = np.zeros(B - n_points, dtype=int)  # copies of trajectory 0, dropped at the end
        sel = np.concatenate([np.arange(n_points), pad])
        y0, p, g, th = _take_lanes((y0, p, g, th), sel)
    carry = _init(model, controller, dt, y0, p, g, th)
    if not early_exit:
        out = _finish(_advance_all(model, controller, dt, n_steps, p, g, th, carry))
        return {k: v[:n_points] for k, v in out.items()}

    trees = (p, g, th, carry)
    index = np.arange(B)  # original position of each slot of the current (compacted) batch
    final = jax.tree_util.tree_map(np.array, carry)  # filled slot by slot at the end
    n = 0
    while n < n_steps:
        n_stop = min(n + segment_steps, n_steps)
        p, g, th, carry = trees
        carry = _advance(model, controller, dt, p, g, th, carry, jnp.int32(n), jnp.int32(n_stop))
        trees = (p, g, th, carry)
        n = n_stop
        active = np.asarray(carry.active)
        n_active = int(active.sum())
        if n_active == 0:
            break
        size = len(index)
        if n_active <= size // 2 and size > max(min_bucket, MIN_WIDTH):
            new_size = max(min_bucket, MIN_WIDTH, 1 << (n_active - 1).bit_length())
            keep = np.flatnonzero(active)
            done = np.flatnonzero(~active)
            _scatter(final, carry, index, done)
            pad = np.full(new_size - n_active, keep[0])
            sel = np.concatenate([keep, pad])
            trees = _take_lanes(trees, sel)
            pc = trees[3]
            mask = np.zeros(new_size, bool)
            mask[:n_active] = True
            trees = (*trees[:3], pc._replace(active=pc.active & jnp.asarray(mask)))
            index = np.concatenate([index[keep], np.full(new_size - n_active, -1)])
    carry = trees[3]
    _scatter(final, carry, index, np.arange(len(index)))
    out = _finish(_Carry(*final))
    return {k: v[:n_points] for k, v in out.items()}


def _scatter(final: _Carry, carry: _Carry, index: np.ndarray, slots: np.ndarray) -> None:
    """Copy the slots of the current batch into their original positions of ``final``
    (padding slots, index -1, are skipped)."""
    slots = slots[index[slots] >= 0]
    if len(slots) == 0:
        return
    dest = index[slots]
    for f_arr, c_arr in zip(
        jax.tree_util.tree_leaves(final), jax.tree_util.tree_leaves(carry), strict=True
    ):
        f_arr[..., dest] = np.asarray(c_arr)[..., slots]


@partial(jax.jit, static_argnames=("model", "controller", "dt", "save_every", "n_saves"))
def _trajectory(model, controller, dt, save_every, n_saves, y0, p, g):
    dtype = y0.dtype

    def inner(k, carry):
        n, y = carry
        return n + 1, _rk4_step(model, controller, p, g, jnp.asarray(n, dtype) * dt, y, dt)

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
    gains: Gains,
    *,
    dt: float,
    t_end: float,
    save_dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """integrate_trajectory(...) -> (t, y): one trajectory saved every save_dt (s).

    y0: (n_state,) initial state. Returns t of shape (T,) and y of shape (T, n_state), with
    T = t_end/save_dt + 1; the same RK4 steps as ``integrate_metrics``, never stopped early.
    """
    y0 = jnp.asarray(y0)
    n_steps = n_steps_for(dt, t_end)
    save_every = n_steps_for(dt, save_dt)
    if n_steps % save_every:
        raise ValueError(f"t_end = {t_end} must be a whole multiple of save_dt = {save_dt}")
    n_saves = n_steps // save_every
    ys = _trajectory(model, controller, dt, save_every, n_saves, y0, params, gains)
    t = np.arange(n_saves + 1) * (save_every * dt)
    return t, np.asarray(ys)
