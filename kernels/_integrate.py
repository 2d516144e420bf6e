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

from collections.abc import Mapping, Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._control import Controller
from ._metrics import METRICS, Metric, Outcome, Step
from ._models import Model
from ._names import Status
from ._params import ArrayLike, ModelParams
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


class _Carry(NamedTuple):
    core: _Core
    metrics: tuple  # one value per carried metric, in record order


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
    core = c.core
    t = jnp.asarray(n, core.E0.dtype) * dt
    y_new = _rk_step(model, controller, tableau, p, g, t, core.y, dt, currents=(core.i1, core.i2))
    t_new = t + dt
    # the plant's energy variables: the metrics' and, here, also the controller's observation
    E, P, Q = model.observe(y_new, p)
    i1, i2 = controller.currents(t_new, E, P, Q, g, p)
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
        i1=jnp.where(take, i1, core.i1),
        i2=jnp.where(take, i2, core.i2),
    )
    return _Carry(core, values)


_STATIC = ("model", "controller", "tableau", "dt", "metrics")


@partial(jax.jit, static_argnames=("model", "controller", "dt", "metrics"))
def _init(model, controller, dt, metrics, y0, p, g, th, n_valid):
    """The carry at t = 0; lanes from n_valid on (padding) start inactive."""
    c = _init_carry(model, controller, dt, metrics, _internal(model, y0), p, g, th)
    active = c.core.active & (jnp.arange(c.core.active.shape[-1]) < n_valid)
    return c._replace(core=c.core._replace(active=active))


def _lanes(tree, start, width: int):
    """The lanes start..start+width-1 (last axis) of every leaf; 0-d leaves are shared."""
    return jax.tree_util.tree_map(
        lambda v: v if v.ndim == 0 else jax.lax.dynamic_slice_in_dim(v, start, width, v.ndim - 1),
        tree,
    )


@partial(jax.jit, static_argnames=(*_STATIC, "width"), donate_argnames=("carry",))
def _advance(model, controller, tableau, dt, metrics, width, p, g, th, carry, n_start, n_stop,
             n_blocks):  # fmt: skip
    """Steps n_start..n_stop-1 of the first n_blocks blocks of ``width`` lanes, block by block;
    a block leaves the loop as soon as none of its trajectories is active. One program for
    every n_blocks: compaction never compiles a new shape."""

    def block(b, carry):
        start = b * width
        pb, gb, tb, cb = _lanes((p, g, th, carry), start, width)

        def cond(state):
            n, c = state
            return (n < n_stop) & jnp.any(c.core.active)

        def body(state):
            n, c = state
            return n + 1, _step(model, controller, tableau, dt, metrics, pb, gb, tb, n, c)

        _, cb = jax.lax.while_loop(cond, body, (n_start, cb))
        return jax.tree_util.tree_map(
            lambda v, u: jax.lax.dynamic_update_slice_in_dim(v, u, start, v.ndim - 1), carry, cb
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
    c = jax.tree_util.tree_map(lambda v: np.asarray(v)[..., :n_points], c)
    core = c.core
    outcome = Outcome(core.status, core.reached, core.lost, core.E_end, core.P_end, core.E0)
    values = iter(c.metrics)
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
    tableau: ButcherTableau = RK4,
    metrics: Sequence[Metric | str] | None = None,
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
    tableau : ButcherTableau
        The explicit RK scheme (default ``RK4``).
    metrics : sequence of Metric or str, optional
        The metric records to stream (default: every registered one, ``METRICS``).

    Returns
    -------
    dict of str to numpy.ndarray
        One array of shape (B,) per metric, in record order, of the record's dtype (floats in
        the computation's dtype).

    Raises
    ------
    ValueError
        y0 of the wrong shape, t_end not a whole number of steps, unknown gains.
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
        B = -(-B // width) * width
    p = _batch_tree(params, n_points, dtype)
    g = _batch_tree(controller.gains_of(gains), n_points, dtype)
    th = _batch_tree(thresholds or Thresholds(), n_points, dtype)
    if B > n_points:
        pad = np.zeros(B - n_points, dtype=int)  # copies of trajectory 0, dropped at the end
        sel = np.concatenate([np.arange(n_points), pad])
        y0, p, g, th = _take_lanes((y0, p, g, th), sel)
    static = (model, controller, tableau, dt, records)
    carry = _init(model, controller, dt, records, y0, p, g, th, jnp.int32(n_points))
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
                         jnp.int32(n_blocks))  # fmt: skip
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
    final = jax.tree_util.tree_map(lambda v: np.asarray(v)[..., order], trees[3])
    return _finish(final, records, n_points)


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
    g = controller.gains_of(gains)
    ys = _trajectory(model, controller, tableau, dt, save_every, n_saves, y0, params, g)
    t = np.arange(n_saves + 1) * (save_every * dt)
    return t, np.asarray(ys)


@partial(jax.jit, static_argnames=("model", "controller"))
def _series(model, controller, t, y, params, g) -> dict[str, jax.Array]:
    ys = y.T
    E, P, Q = model.observe(ys, params)
    i1, i2 = controller.currents(t, E, P, Q, g, params)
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
) -> dict[str, np.ndarray]:
    """trajectory_series(model, controller, t, y, params, gains) -> the observables of a
    saved trajectory, in one compiled call.

    Parameters
    ----------
    t : array, shape (T,)
        Times, s.
    y : array, shape (T, n_state)
        States (``integrate_trajectory``'s output).

    Returns
    -------
    dict of str to numpy.ndarray, each of shape (T,)
        phi1, v1, phi2, v2 (rad, rad/s; ``Model.series``: reconstructed for the averaged
        forms), E (rad^2/s^2), P, Q (unitless, the model's observation (9), (13)), Delta
        (rad), i1, i2 (A, the law on that observation).
    """
    out = _series(
        model, controller, jnp.asarray(t), jnp.asarray(y), params, controller.gains_of(gains)
    )
    return {k: np.asarray(v) for k, v in out.items()}
