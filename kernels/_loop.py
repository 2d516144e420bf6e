"""The closed loop and one step of it: the verdict state the integrator carries, the ideal and
the realistic step, and the metrics' view of a step (SPEC section 3).

The closed loop is composed of parts: the plant (``Model.rhs`` with the rig's
``ModelParams``), the observation (``Model.observe``: the (E, P, Q) the controller and the
metrics see), the law (``Controller.currents``) and the actuation (the coil currents enter
the plant as they are). The carry holds the verdict state (``Core``) and one value per
carried metric record (``kernels.METRICS``). The per-step arithmetic of a trajectory never
looks at any other trajectory. Everything here runs inside the programs that
``kernels._integrate`` compiles; ``prog`` is their static ``Program``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._control import Controller
from ._metrics import Metric, Step
from ._models import ANGLES, Model
from ._names import Status
from ._params import ArrayLike, ModelParams
from ._philox import NoiseKey
from ._realism import Realism, estimate, measure
from ._rk import rk_step
from ._spec import Inputs, Loop, Program

__all__ = ["closed_loop"]


class Core(NamedTuple):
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


class Carry(NamedTuple):
    core: Core
    metrics: tuple  # one value per carried metric, in record order
    ctl: Any = None  # the realistic loop's controller memory (Ctl), else None
    loop: Loop | None = None  # the realistic loop's inputs (leaves 0-d or (B,)), else None


class Ctl(NamedTuple):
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


def _closed_loop(model: Model, controller: Controller, p: ModelParams, g, rows=False):
    rhs = model.rhs_rows if rows else model.rhs

    def f(t, y):
        obs = model.observe(y, p)  # observation
        i1, i2 = controller.currents(t, obs, g, p)  # law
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


def closed_loop_rk(prog: Program, p: ModelParams, g, t, y, currents=None):
    """One RK step (``prog.tableau``, ``prog.dt``) of the closed loop on the model's internal
    state (see ``internal``).

    ``currents``: (i1, i2) already known at (t, y); stage 1 (c_1 = 0 in every explicit
    tableau) then skips the observation and the law.
    """
    model = prog.model
    rows = model.rhs_rows is not None
    f = _closed_loop(model, prog.controller, p, g, rows=rows)
    k1 = None
    if currents is not None:
        k1 = (model.rhs_rows if rows else model.rhs)(t, y, p, *currents)
    return rk_step(f, t, y, prog.dt, prog.tableau, k1=k1)


def internal(model: Model, y):
    """The state as the integrator carries it: a tuple of rows for models with ``rhs_rows``,
    else the stacked (n_state, ...) array."""
    return tuple(y[i] for i in range(model.n_state)) if model.rhs_rows is not None else y


def stacked(y):
    """The (n_state, ...) array of an ``internal`` state."""
    return jnp.stack(y) if isinstance(y, tuple) else y


def _all_finite(y):
    if isinstance(y, tuple):
        ok = jnp.isfinite(y[0])
        for row in y[1:]:
            ok = ok & jnp.isfinite(row)
        return ok
    return jnp.all(jnp.isfinite(y), axis=0)


def kicked(model: Model, inputs: Inputs, n, t, y):
    """The internal state y at step n (time t) after ``inputs.kick`` where its step is n
    (unchanged elsewhere, and without a kick)."""
    kick = inputs.kick
    if kick is None:  # static: the carry's structure
        return y
    y_s = stacked(y)
    moved = model.kick(t, y_s, kick.du, inputs.params)
    return internal(model, jnp.where(n == kick.step, moved, y_s))


def select(mask, a, b):
    """Leaf by leaf: a where mask, else b."""
    return jax.tree_util.tree_map(lambda u, v: jnp.where(mask, u, v), a, b)


def carried(metrics: tuple[Metric, ...]) -> tuple[Metric, ...]:
    """The records that keep a value in the carry (the others only finish)."""
    return tuple(m for m in metrics if m.carried)


def _view(prev: Core, times, obs, crossing, inputs: Inputs, s_prev) -> Step:
    """The metrics' view of a step from the core before it (``prev``: the last kept state),
    ``times`` = (t_prev, t, dt), the new state's observation ``obs`` = (E, P, Q, i1, i2, s),
    ``crossing`` = (taken, reached_now, frac, reached) and the share ``s_prev`` of ``prev``."""
    t_prev, t, dt = times
    E, P, Q, i1, i2, s = obs
    taken, reached_now, frac, reached = crossing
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
        s_prev=s_prev,
        reached=reached,
        taken=taken,
        reached_now=reached_now,
        frac=frac,
        E_prev=prev.E_end,
        P_prev=prev.P_end,
        i1_prev=prev.i1,
        i2_prev=prev.i2,
        E0=prev.E0,
        params=inputs.params,
        gains=inputs.gains,
        thresholds=inputs.thresholds,
    )


def init_carry(prog: Program, y0, inputs: Inputs, loop: Loop | None) -> Carry:
    """The carry at t = 0 of the ideal loop (``loop`` None) or of the realistic one (a
    batched ``Loop``, which rides in the carry)."""
    if loop is not None:
        return _init_real(prog, y0, inputs, loop)._replace(loop=loop)
    p, g = inputs.params, inputs.gains
    E, P, Q = prog.model.observe(y0, p)
    i1, i2 = prog.controller.currents(0.0, (E, P, Q), g, p)
    return _init_core(prog, y0, inputs, (E, P, Q), (i1, i2))


def _init_core(prog: Program, y0, inputs: Inputs, obs, currents) -> Carry:
    """The carry at t = 0 from the plant's observation ``obs`` = (E, P, Q) (the metrics')
    and the currents the plant starts with."""
    model, th = prog.model, inputs.thresholds
    E, P, Q = obs
    i1, i2 = currents
    s = prog.controller.sign * P
    finite = _all_finite(y0) & jnp.isfinite(E) & jnp.isfinite(P) & (E > 0)
    valid = model.amplitude(y0, inputs.params) <= th.phi_max
    singular = (jnp.abs(P) >= th.p_singular) if model.singular else jnp.zeros_like(finite)
    status = jnp.where(
        ~finite, Status.NONFINITE, jnp.where(~valid, Status.INVALID, jnp.where(singular, 3, 0))
    ).astype(jnp.int32)
    # the tie rule: reached iff s >= s_reach, at t = 0 from the exact initial share where the
    # caller gives it (a grid's sign * P0), else from the state y0
    s_init = s if inputs.s0 is None else inputs.s0
    reached = finite & valid & (s_init >= th.s_reach)
    zero = jnp.zeros_like(E)
    # currents of a law that ignores the state (none, open loop) may be 0-d: widen to (B,)
    i1, i2 = i1 + zero, i2 + zero
    core = Core(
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
    times = (0.0, 0.0, prog.dt)
    crossing = (core.active, reached, zero, reached)
    st = _view(core, times, (E, P, Q, i1, i2, s), crossing, inputs, s)
    return Carry(core, tuple(m.init(st) for m in carried(prog.metrics)))


def step(prog: Program, inputs: Inputs, n, c: Carry) -> Carry:
    """Advance every trajectory of the batch by one RK step (step ``n``, from t = n dt) and
    update its metrics."""
    if c.loop is not None:  # the realistic loop (static: the carry's structure)
        return _step_real(prog, inputs, n, c)
    model, controller, dt = prog.model, prog.controller, prog.dt
    p, g = inputs.params, inputs.gains
    core = c.core
    t = jnp.asarray(n, core.E0.dtype) * dt
    y_new = closed_loop_rk(prog, p, g, t, core.y, currents=(core.i1, core.i2))
    y_new = kicked(prog.model, inputs, n + 1, t + dt, y_new)
    # the plant's energy variables: the metrics' and, here, also the controller's observation
    E, P, Q = model.observe(y_new, p)
    i1, i2 = controller.currents(t + dt, (E, P, Q), g, p)
    core, values, _ = _judge(prog, inputs, c, t, (y_new, (E, P, Q)), ((i1, i2), (i1, i2)))
    return Carry(core, values)


def _judge(prog: Program, inputs: Inputs, c: Carry, t, new, currents):
    """The verdict of one step and the metrics' update, from ``new`` = (y_new, obs): the new
    state (time t + dt) and its observation (E, P, Q) in the plant's own energy variables.

    ``currents`` = (i_left, i_right): the currents at the end of the step (the metrics'
    view: held commands keep their value up to the step's end) and the ones the next step
    starts with (the carry's). Returns (core, metric values, taken).
    """
    model, th, dt = prog.model, inputs.thresholds, prog.dt
    y_new, (E, P, Q) = new
    i_left, i_right = currents
    core = c.core
    t_new = t + dt
    s = prog.controller.sign * P
    finite = _all_finite(y_new) & jnp.isfinite(E) & jnp.isfinite(P)
    valid = model.amplitude(y_new, inputs.params) <= th.phi_max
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
    s_prev = prog.controller.sign * core.P_end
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
    obs = (E, P, Q, i1, i2, s)
    st = _view(core, (t, t_new, dt), obs, (take, new_reach, frac, reached), inputs, s_prev)
    values = tuple(m.update(v, st) for m, v in zip(carried(prog.metrics), c.metrics, strict=True))
    core = Core(
        y=select(take, y_new, core.y),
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


def _controller_view(model: Model, y, p, loop: Loop, obs, measured):
    """The (E, P, Q) the controller computes: from the measured angles and estimated
    velocities (sensor stage; with the observer's rig), else from the exact state as an
    observer of the rig ``loop.observer`` reads it (None: the plant's own rig, i.e. ``obs``)."""
    pc, rz = loop
    po = p if pc is None else pc
    if rz.sensing:
        phi1, v1, phi2, v2 = measured
        return model.observe(jnp.stack([phi1, v1, phi2, v2]), po)
    if pc is None:
        return obs
    return model.observe_by(y, p, pc)


def _command(controller: Controller, p, g, pc, t, view):
    """The law's currents on the controller's view (A; the controller's current limit
    included)."""
    po = p if pc is None else pc
    return controller.currents(t, view, g, po)


def _init_real(prog: Program, y0, inputs: Inputs, loop: Loop) -> Carry:
    model, dt = prog.model, prog.dt
    p, g = inputs.params, inputs.gains
    pc, rz = loop
    obs = model.observe(y0, p)
    zero = jnp.zeros_like(obs[0])
    measured, back = (None,) * 4, (None, None)
    if rz.sensing:  # the estimator starts settled: true velocities, angles extrapolated back
        T = dt if rz.daq_every is None else dt * rz.daq_every.astype(zero.dtype)
        phi1, phi2 = measure(y0[0], y0[2], rz, 0)
        v1, v2 = y0[1] + zero, y0[3] + zero
        measured, back = (phi1, v1, phi2, v2), (phi1 - T * v1, phi2 - T * v2)
    view = _controller_view(model, y0, p, loop, obs, measured)
    u1, u2 = _command(prog.controller, p, g, pc, 0.0, view)
    u1, u2 = u1 + zero, u2 + zero
    # the coil starts settled at its first command; a held command applies from t = 0
    c = _init_core(prog, y0, inputs, obs, (u1, u2))
    if not (rz.sampled or rz.coil):  # a continuous controller keeps no memory
        return c
    phi1, v1, phi2, v2 = measured
    return c._replace(ctl=Ctl(u1, u2, phi1, phi2, back[0], back[1], v1, v2))


def _step_real(prog: Program, inputs: Inputs, n, c: Carry) -> Carry:
    """One step of the realistic loop (kernels._realism): the plant over the step with the
    held command, the coil states or the continuous law at every RK stage; then the
    metrics in the plant's own energy variables and the controller at the new instant."""
    model, controller, tableau, dt = prog.model, prog.controller, prog.tableau, prog.dt
    p, g = inputs.params, inputs.gains
    core, ctl = c.core, c.ctl
    pc, rz = c.loop
    t = jnp.asarray(n, core.E0.dtype) * dt
    rhs = model.rhs_rows if model.rhs_rows is not None else model.rhs

    def law_at(t_, y_):  # the continuous controller at an RK stage
        obs_ = model.observe(y_, p) if pc is None else model.observe_by(y_, p, pc)
        return _command(controller, p, g, pc, t_, obs_)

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
    y_new = kicked(model, inputs, n + 1, t + dt, y_new)
    obs = model.observe(y_new, p)  # the plant's own energy variables: the metrics'
    measured, back = (None,) * 4, (None, None)
    sample = None  # a DAQ instant (None: every step is one)
    if rz.sensing and rz.daq_every is None:
        phi1, phi2 = measure(y_new[0], y_new[2], rz, n + 1)
        v1 = estimate(phi1, ctl.phi1, ctl.phi1_b, ctl.v1, rz, dt)
        v2 = estimate(phi2, ctl.phi2, ctl.phi2_b, ctl.v2, rz, dt)
        measured, back = (phi1, v1, phi2, v2), (ctl.phi1, ctl.phi2)
    elif rz.sensing:  # samples every daq_every steps, numbered k = (n + 1) / daq_every
        every = rz.daq_every
        sample = jnp.remainder(n + 1, every) == 0
        T = dt * every.astype(obs[0].dtype)
        phi1, phi2 = measure(y_new[0], y_new[2], rz, (n + 1) // every)
        v1 = estimate(phi1, ctl.phi1, ctl.phi1_b, ctl.v1, rz, T)
        v2 = estimate(phi2, ctl.phi2, ctl.phi2_b, ctl.v2, rz, T)
        new_ctl = (phi1, v1, phi2, v2, ctl.phi1, ctl.phi2)
        old_ctl = (ctl.phi1, ctl.v1, ctl.phi2, ctl.v2, ctl.phi1_b, ctl.phi2_b)
        phi1, v1, phi2, v2, b1, b2 = select(sample, new_ctl, old_ctl)
        measured, back = (phi1, v1, phi2, v2), (b1, b2)
    view = _controller_view(model, y_new, p, c.loop, obs, measured)
    u1, u2 = _command(controller, p, g, pc, t + dt, view)
    if rz.sampled and rz.update_every is not None:
        due = jnp.remainder(n + 1, rz.update_every) == 0
        u1, u2 = jnp.where(due, u1, ctl.u1), jnp.where(due, u2, ctl.u2)
    elif sample is not None:  # the law updates at every DAQ instant
        u1, u2 = jnp.where(sample, u1, ctl.u1), jnp.where(sample, u2, ctl.u2)
    if rz.coil:
        i_left = i_right = coil
    elif rz.sampled:
        i_left, i_right = (ctl.u1, ctl.u2), (u1, u2)
    else:
        i_left = i_right = (u1, u2)
    core_new, values, take = _judge(prog, inputs, c, t, (y_new, obs), (i_left, i_right))
    if ctl is None:
        return Carry(core_new, values, None, c.loop)
    phi1, v1, phi2, v2 = measured
    ctl_new = select(take, Ctl(u1, u2, phi1, phi2, back[0], back[1], v1, v2), ctl)
    return Carry(core_new, values, ctl_new, c.loop)


# -- the inputs as the compiled loop takes them ------------------------------------------------


def batch_tree(tree, B: int, dtype):
    """Leaves as arrays of ``dtype``: per-trajectory leaves broadcast to (B,), uniform
    (0-d) leaves kept 0-d, so the step multiplies by one scalar instead of streaming a
    (B,) array per parameter and stage (benchmarks/RESULTS.md)."""

    def leaf(v):
        v = jnp.asarray(v, dtype)
        return v if v.ndim == 0 else jnp.broadcast_to(v, (B,))

    return jax.tree_util.tree_map(leaf, tree)


def loop_inputs(model: Model, loop: Loop | None, B: int, dtype) -> Loop | None:
    """The Loop as the compiled loop takes it: the observer's rig 0-d or (B,) like the
    parameters (``batch_tree``), the stages' floats (B,), update_every and daq_every int32
    and the noise key uint32 0-d or (B,); None for the ideal loop (no observer rig, no stage
    on), which then runs the ideal code path."""
    if loop is None or loop.ideal:
        return None
    realism = loop.realism or Realism()
    pc = None if loop.observer is None else batch_tree(loop.observer, B, dtype)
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
        realism._replace(update_every=None, noise_key=None, daq_every=None),
    )
    every = None if realism.update_every is None else lanes(realism.update_every, jnp.int32)
    daq = None if realism.daq_every is None else lanes(realism.daq_every, jnp.int32)
    key = None
    if realism.noise_key is not None:
        key = NoiseKey(*(lanes(k, jnp.uint32) for k in realism.noise_key))
    return Loop(pc, floats._replace(update_every=every, noise_key=key, daq_every=daq))
