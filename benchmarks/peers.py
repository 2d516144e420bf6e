"""Peers of the project's integrator on one benchmark problem (SPEC section 7).

Every peer computes the same function: the full model (6)-(7) with the smooth sgn
tanh(v / friction_eps), the closed-loop ``feedback`` law (22) i1 = -i0 Q, i2 = +i0 Q with
Q = E12 / sqrt(E11 E22) of the energy matrix (9) (clipped to [-1, 1], the sqrt argument
floored at 1e-300), from initial states (15) at delta = 0, and returns the success label of
SPEC section 3 as made precise in docs/ARCHITECTURE.md ("Metric semantics"): reached
s = -P >= s_reach at some step, and s >= s_hold at every later step until t_end or the
first step with E < e_floor E(0); a non-finite state or abs(phi) > phi_max fails.

Each peer re-implements the vector field in its own idiom (that is the point):

- ``jax_fused``: one jitted ``lax.fori_loop`` (or an early-exit ``lax.while_loop`` over
  blocks of steps) with the vector field inlined on four (B,) arrays; the reference for what
  XLA can do on this machine.
- ``diffrax_fixed`` / ``diffrax_adaptive``: ``jax.vmap`` over ``diffrax.diffeqsolve``, classic
  RK4 at a constant step, or Tsit5 with a PID controller; the label comes from P saved on a
  grid (``save_dt``).
- ``numba_prange``: ``@njit(parallel=True)``, ``prange`` over trajectories, scalar RK4 inside,
  the label streamed, each trajectory leaving as soon as its verdict is decided.
- ``numpy_vec``: RK4 on (B,) arrays, the batch compacted to the undecided trajectories.
- ``scipy_ivp``: ``scipy.integrate.solve_ivp`` per trajectory (DOP853 by default), t_eval on a
  grid, a terminal event at the energy floor.

Every peer takes ``(y0, i0, prob)`` with y0 of shape (4, B) (phi1, v1, phi2, v2 in rad and
rad/s), i0 of shape (B,) in A, and a ``BenchProblem``; it returns a ``PeerResult`` of the
labels, the number of (trajectory, RK step) pairs it actually computed, and, for the
fixed-step peers, the state at each trajectory's stop (a decided trajectory is frozen, as in
the project's integrator). ``project`` runs the project's own ``K.integrate_metrics`` on the
same arrays, and ``margins`` says how far each trajectory's verdict is from flipping.

Where each lives: ``peers_problem`` (the problem, the result, the points, the label on
samples), ``peers_jax`` (a, b), ``peers_numba`` (c, ``margins``), ``peers_numpy`` (numpy and
scipy); this module has the project's own runs and the table of every peer (``PEERS``).
"""

from __future__ import annotations

from functools import partial

import numpy as np
from peers_jax import Q_FORMS, diffrax_adaptive, diffrax_fixed, jax_fused, jax_fused_step_cost
from peers_numba import margins, numba_prange
from peers_numpy import numpy_vec, scipy_ivp
from peers_problem import BenchProblem, PeerResult, labels_from_samples, make_points

import kernels as K

__all__ = [
    "PEERS",
    "Q_FORMS",
    "BenchProblem",
    "PeerResult",
    "diffrax_adaptive",
    "diffrax_fixed",
    "jax_fused",
    "jax_fused_step_cost",
    "labels_from_samples",
    "make_points",
    "margins",
    "numba_prange",
    "numpy_vec",
    "on_devices",
    "project",
    "scipy_ivp",
]

# -- the project ------------------------------------------------------------------------------


def project(y0, i0, prob: BenchProblem, *, early_exit: bool = True, **kw) -> PeerResult:
    """The project's integrator ``K.integrate_metrics`` (FULL, feedback) on the same arrays.

    steps counts the steps of the full horizon up to each trajectory's stop (the work the
    compacted early-exit batch does, padding aside). The metrics themselves:
    ``project_metrics``.
    """
    m = project_metrics(y0, i0, prob, early_exit=early_exit, **kw)
    steps = int(np.round(m["t_stop"] / prob.dt).sum()) if early_exit else y0.shape[1] * prob.n_steps
    return PeerResult(m["success"].astype(bool), steps, None)


def project_metrics(
    y0, i0, prob: BenchProblem, *, early_exit: bool = True, metrics=None, **kw
) -> dict:
    """The metrics (``metrics``: the records, default all) of ``project``; ``kw``: the
    fields of ``K.Schedule``."""
    import jax.numpy as jnp

    ctrl = K.Controller("feedback")
    return K.integrate_metrics(
        K.Spec(K.FULL, ctrl, dt=prob.dt, t_end=prob.t_end, metrics=metrics),
        jnp.asarray(y0),
        K.Inputs(prob.model_params(), K.Gains(i0=jnp.asarray(i0)), prob.thresholds()),
        schedule=K.Schedule(early_exit=early_exit, **kw),
    )


def on_devices(fn, y0, i0, n_parts: int):
    """Run fn(y0_part, i0_part) -> PeerResult on n_parts JAX CPU devices, one thread each.

    The batch is cut into n_parts contiguous parts (a process needs
    XLA_FLAGS=--xla_force_host_platform_device_count=N, set before JAX starts, to have N CPU
    devices). XLA releases the GIL while it runs, so the parts run in parallel.
    """
    import jax

    if n_parts <= 1:
        return fn(y0, i0)
    from concurrent.futures import ThreadPoolExecutor

    devs = jax.devices("cpu")
    if len(devs) < n_parts:
        raise RuntimeError(
            f"on_devices needs {n_parts} CPU devices, JAX has {len(devs)}: set XLA_FLAGS="
            f"--xla_force_host_platform_device_count={n_parts} before importing jax"
        )
    cuts = np.linspace(0, y0.shape[1], n_parts + 1).astype(int)

    def part(k):
        with jax.default_device(devs[k]):
            sl = slice(cuts[k], cuts[k + 1])
            return fn(y0[:, sl], i0[sl])

    with ThreadPoolExecutor(n_parts) as ex:
        outs = list(ex.map(part, range(n_parts)))
    y_end = None if outs[0].y_end is None else np.concatenate([o.y_end for o in outs], axis=1)
    return PeerResult(np.concatenate([o.labels for o in outs]), sum(o.steps for o in outs), y_end)


#: the metrics of ``project_labels``: what the numba and numpy peers compute (the success label
#: and the step of each trajectory's verdict), instead of every registered metric
LABEL_METRICS = ("success", "t_stop")

#: name -> (function, kind) of every peer; kind "fixed" peers share the project's time grid
PEERS = {
    # the project's own loop at one RK step per loop iteration (before STEPS_PER_ITERATION = 2)
    "project_1step": (partial(project, steps_per_iteration=1), "fixed"),
    # the project computing only what numba computes (like for like; `project` streams every
    # registered metric, as `sweep run` does)
    "project_labels": (partial(project, metrics=LABEL_METRICS), "fixed"),
    "jax_fused": (jax_fused, "fixed"),
    "jax_fused_ee": (partial(jax_fused, early_exit=True), "fixed"),
    "jax_fused_sqrt": (partial(jax_fused, q="sqrt"), "fixed"),
    "diffrax_fixed": (diffrax_fixed, "sampled"),
    "diffrax_fixed_sqrt": (partial(diffrax_fixed, q="sqrt"), "sampled"),
    "diffrax_adaptive": (diffrax_adaptive, "adaptive"),
    "numba_prange": (numba_prange, "fixed"),
    "numpy_vec": (numpy_vec, "fixed"),
    "scipy_ivp": (scipy_ivp, "adaptive"),
}
