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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, partial
from typing import ClassVar, NamedTuple  # ClassVar: module level, for dataclass fields

import numpy as np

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


@dataclass(frozen=True)
class BenchProblem:
    """The benchmark problem: rig parameters (8), step, horizon and success thresholds.

    Omega (rad/s), beta (1), zeta1, zeta2 (1/s), alpha (1), kmag = a/(b J) (1/(s^2 A)),
    b (rad^2), R (ohm, coil resistance: the project's coil_energy), friction_eps (rad/s);
    dt, t_end (s); thresholds as in ``K.Thresholds``. Built from a rig (``from_rig``), a Table 2
    preset (``from_preset``) or a sweep config (``from_config``).
    """

    Omega: float
    beta: float
    zeta1: float
    zeta2: float
    alpha: float
    kmag: float
    b: float
    R: float
    friction_eps: float = 1e-3
    dt: float = 1e-3
    t_end: float = 20.0
    s_reach: float = 0.9
    s_hold: float = 0.5
    e_floor: float = 0.01
    phi_max: float = 1.2

    @classmethod
    def from_rig(cls, rig: K.RigParams, friction_eps: float = 1e-3, **kw) -> BenchProblem:
        """from_rig(rig, friction_eps, dt=, t_end=, ...) -> the problem of a rig (8)."""
        p = K.model_params(rig, friction_eps)
        fields = ("Omega", "beta", "zeta1", "zeta2", "alpha", "kmag", "b", "R", "friction_eps")
        return cls(**{f: float(getattr(p, f)) for f in fields}, **kw)

    @classmethod
    def from_preset(cls, magnets: str = "small", friction_eps: float = 1e-3, **kw) -> BenchProblem:
        """from_preset(magnets, friction_eps, dt=, t_end=, ...) -> the problem for a preset."""
        return cls.from_rig(K.PRESETS[magnets], friction_eps, **kw)

    @classmethod
    def from_config(cls, cfg) -> BenchProblem:
        """from_config(cfg) -> the problem of a sweep ``Config``: its rig (the Table 2 preset
        with the [model.params] overrides), friction width, step, horizon and thresholds.

        The peers implement the full model, the ``feedback`` law (22) for target 2, float64:
        a config asking for anything else is a ValueError naming the key.
        """
        from sweep.run.batch import rig_params

        need = {
            "model.kind": (cfg.model.kind, "full"),
            "model.friction_smoothing": (cfg.model.friction_smoothing, "tanh"),
            "control.law": (cfg.control.law, "feedback"),
            "control.target": (cfg.control.target, 2),
            "integrator.precision": (cfg.integrator.precision, "float64"),
        }
        for key, (got, want) in need.items():
            if got != want:
                raise ValueError(f"{key} = {got!r}: the benchmark peers implement only {want!r}")
        return cls.from_rig(
            rig_params(cfg),
            cfg.model.friction_eps,
            dt=cfg.integrator.dt,
            t_end=cfg.integrator.t_end,
            s_reach=cfg.success.s_reach,
            s_hold=cfg.success.s_hold,
            e_floor=cfg.success.e_floor,
            phi_max=cfg.model.phi_max,
        )

    @property
    def n_steps(self) -> int:
        return K.n_steps_for(self.dt, self.t_end)

    @property
    def consts(self) -> tuple[float, ...]:
        """(W2, c1, c2, ca, cb, km2, ib, ie, W26): the folded constants of (6)-(7).

        dv1/dt = -W2 phi1 - [c1 tanh(ie v1) + ca dv + cb dphi - W26 phi1^3 + km2 i0 Q phi1
        exp(-ib phi1^2)], dv2/dt likewise with c2, -ca, -cb and -km2 (i2 = +i0 Q, i1 = -i0 Q).
        """
        W = self.Omega
        W2 = W * W
        return (
            W2,
            2.0 * W * self.zeta1,
            2.0 * W * self.zeta2,
            2.0 * W * self.alpha,
            W2 * self.beta,
            2.0 * self.kmag,
            1.0 / self.b,
            1.0 / self.friction_eps,
            W2 / 6.0,
        )

    def model_params(self) -> K.ModelParams:
        return K.ModelParams(
            Omega=self.Omega,
            beta=self.beta,
            zeta1=self.zeta1,
            zeta2=self.zeta2,
            alpha=self.alpha,
            kmag=self.kmag,
            b=self.b,
            friction_eps=self.friction_eps,
            R=self.R,
        )

    def thresholds(self) -> K.Thresholds:
        return K.Thresholds(
            s_reach=self.s_reach, s_hold=self.s_hold, e_floor=self.e_floor, phi_max=self.phi_max
        )


class PeerResult(NamedTuple):
    """labels: success (B,) bool; steps: (trajectory, RK step) pairs computed;
    y_end: (4, B) state at each trajectory's stop, or None where the peer has none."""

    labels: np.ndarray
    steps: int
    y_end: np.ndarray | None = None


def make_points(n: int, seed: int = 0, prob: BenchProblem | None = None):
    """make_points(n, seed) -> (y0 (4, n), i0 (n,), epd (3, n)): random benchmark points.

    E0 in [5, 40] rad^2/s^2, P0 in [-0.9, 0.9], Delta0 in [0, 2 pi), i0 in [0.05, 0.5] A,
    mapped by (15) at delta = 0. The first m points of n > m are the m points of ``m``.
    """
    prob = prob or BenchProblem.from_preset()
    rng = np.random.default_rng(seed)
    u = rng.random((n, 4)).T  # row by row: a prefix of points is the same points
    E0 = 5.0 + 35.0 * u[0]
    P0 = -0.9 + 1.8 * u[1]
    D0 = 2.0 * np.pi * u[2]
    i0 = 0.05 + 0.45 * u[3]
    y0 = np.asarray(K.state_from_epd(E0, P0, D0, 0.0, prob.Omega), np.float64)
    return y0, i0, np.stack([E0, P0, D0])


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


# -- the label on samples (for the peers that save a grid) ----------------------------------


def labels_from_samples(phi1, v1, phi2, v2, prob: BenchProblem, valid_len=None) -> np.ndarray:
    """labels_from_samples(phi1, v1, phi2, v2, prob) -> success (B,) from samples (T, B).

    The metric semantics applied on the sample grid instead of every step: reached at the
    first sample with s >= s_reach, lost at a later sample with s < s_hold, stopped at the
    first sample with E < e_floor E(0), failed at a non-finite or abs(phi) > phi_max sample.
    valid_len (B,) limits trajectory j to its first valid_len[j] samples.
    """
    W2 = prob.Omega * prob.Omega
    E11 = 0.5 * (v1 * v1 + W2 * phi1 * phi1)
    E22 = 0.5 * (v2 * v2 + W2 * phi2 * phi2)
    E = E11 + E22
    with np.errstate(invalid="ignore", divide="ignore"):
        s = -(E11 - E22) / E
    T, B = E.shape
    idx = np.arange(T)[:, None]
    inside = np.ones((T, B), bool) if valid_len is None else idx < np.asarray(valid_len)[None]
    bad = ~(np.isfinite(E) & (np.abs(phi1) <= prob.phi_max) & (np.abs(phi2) <= prob.phi_max))
    floor = (E < prob.e_floor * E[0]) & (idx > 0)

    def first(mask):
        return np.where(mask.any(axis=0), mask.argmax(axis=0), T)

    t_bad = first(bad & inside)
    t_reach = first((s >= prob.s_reach) & inside)
    t_lost = first((s < prob.s_hold) & inside & (idx > t_reach[None]))
    t_last = np.full(B, T - 1) if valid_len is None else np.asarray(valid_len) - 1
    t_end = np.minimum(first(floor & inside), t_last)  # the natural stop: floor or horizon
    return (t_reach <= t_end) & (t_lost > t_end) & (t_bad > t_end)


# -- (a) hand-fused JAX -----------------------------------------------------------------------


#: how the JAX peers write Q = A12 / sqrt(A11 A22): "rsqrt" (A12 * rsqrt, what XLA makes of
#: any a / sqrt(b); scalar code on AVX2) or "sqrt" (a divide by max(sqrt, floor): vectorized
#: on every ISA, as the project writes it); each peer's rows take both, the best is its reference
Q_FORMS = ("rsqrt", "sqrt")


def _jax_acc(p1, v1, p2, v2, g, c, q="rsqrt"):
    """(dv1/dt, dv2/dt) of (6)-(7) + (22) in plain JAX, the folded constants ``c`` inlined;
    the hand-fused loop and the diffrax peer share it (one JAX idiom). q: ``Q_FORMS``."""
    import jax
    import jax.numpy as jnp

    W2, c1, c2, ca, cb, km2, ib, ie, W26 = c
    A11 = v1 * v1 + W2 * p1 * p1  # 2 E11 of (9)
    A22 = v2 * v2 + W2 * p2 * p2
    A12 = v1 * v2 + W2 * p1 * p2
    if q == "rsqrt":
        Q = A12 * jax.lax.rsqrt(jnp.maximum(A11 * A22, 4e-300))
    else:
        Q = A12 / jnp.maximum(jnp.sqrt(A11 * A22), 2e-150)
    Q = jnp.clip(Q, -1.0, 1.0)
    gq = g * Q
    dv = v1 - v2
    dp = p1 - p2
    f1 = c1 * jnp.tanh(v1 * ie) + ca * dv + cb * dp - W26 * p1 * p1 * p1
    f1 = f1 + km2 * gq * p1 * jnp.exp(-(p1 * p1) * ib)
    f2 = c2 * jnp.tanh(v2 * ie) - ca * dv - cb * dp - W26 * p2 * p2 * p2
    f2 = f2 - km2 * gq * p2 * jnp.exp(-(p2 * p2) * ib)
    return -W2 * p1 - f1, -W2 * p2 - f2


def _jax_rk4(y, g, c, h, q="rsqrt"):
    """One classic RK4 step of (6)-(7) + (22) on four (B,) arrays, the vector field inlined."""

    def acc(p1, v1, p2, v2):
        return _jax_acc(p1, v1, p2, v2, g, c, q)

    p1, v1, p2, v2 = y
    hh = 0.5 * h
    a1, b1 = acc(p1, v1, p2, v2)
    u1, u2 = v1 + hh * a1, v2 + hh * b1
    a2, b2 = acc(p1 + hh * v1, u1, p2 + hh * v2, u2)
    w1, w2 = v1 + hh * a2, v2 + hh * b2
    a3, b3 = acc(p1 + hh * u1, w1, p2 + hh * u2, w2)
    z1, z2 = v1 + h * a3, v2 + h * b3
    a4, b4 = acc(p1 + h * w1, z1, p2 + h * w2, z2)
    s6 = h / 6.0
    return (
        p1 + s6 * (v1 + 2.0 * (u1 + w1) + z1),
        v1 + s6 * (a1 + 2.0 * (a2 + a3) + a4),
        p2 + s6 * (v2 + 2.0 * (u2 + w2) + z2),
        v2 + s6 * (b1 + 2.0 * (b2 + b3) + b4),
    )


def _jax_label_step(prob: BenchProblem, carry, g, E0, q="rsqrt"):
    """One step plus the minimal label logic, in the 2E scale (no division)."""
    import jax.numpy as jnp

    y, act, rea, fail = carry
    W2 = prob.Omega * prob.Omega
    yn = _jax_rk4(y, g, prob.consts, prob.dt, q)
    p1, v1, p2, v2 = yn
    A11 = v1 * v1 + W2 * p1 * p1
    A22 = v2 * v2 + W2 * p2 * p2
    E2 = A11 + A22  # 2E
    D = A22 - A11  # s * 2E
    ok = (jnp.abs(p1) <= prob.phi_max) & (jnp.abs(p2) <= prob.phi_max) & (E2 < jnp.inf)
    take = act & ok
    rea = rea | (take & (D >= prob.s_reach * E2))
    lost = take & rea & (D < prob.s_hold * E2)
    fail = fail | (act & ~ok) | lost
    act = take & ~lost & ~(E2 < prob.e_floor * E0)
    y = tuple(jnp.where(take, a, b) for a, b in zip(yn, y, strict=True))
    return y, act, rea, fail


def _jax_init(prob: BenchProblem, y):
    import jax.numpy as jnp

    W2 = prob.Omega * prob.Omega
    p1, v1, p2, v2 = y
    A11 = v1 * v1 + W2 * p1 * p1
    A22 = v2 * v2 + W2 * p2 * p2
    E2 = A11 + A22
    ok = (jnp.abs(p1) <= prob.phi_max) & (jnp.abs(p2) <= prob.phi_max) & (E2 < jnp.inf)
    ok = ok & (E2 > 0)
    return (y, ok, ok & (A22 - A11 >= prob.s_reach * E2), ~ok), E2


@cache
def _jax_fused_fn(prob: BenchProblem, early_exit: bool, block: int, q: str = "rsqrt"):
    import jax

    n_steps = prob.n_steps

    if not early_exit:

        @partial(jax.jit, donate_argnums=(0,))
        def run(y, g):
            carry, E0 = _jax_init(prob, y)
            body = lambda n, c: _jax_label_step(prob, c, g, E0, q)  # noqa: E731
            y, _, rea, fail = jax.lax.fori_loop(0, n_steps, body, carry)
            return y, rea & ~fail, n_steps

        return run

    blk = max(d for d in range(1, min(block, n_steps) + 1) if n_steps % d == 0)

    @partial(jax.jit, donate_argnums=(0,))
    def run_ee(y, g):
        carry, E0 = _jax_init(prob, y)
        inner = lambda k, c: _jax_label_step(prob, c, g, E0, q)  # noqa: E731

        def cond(s):
            return (s[0] < n_steps) & s[1][1].any()

        def body(s):
            return s[0] + blk, jax.lax.fori_loop(0, blk, inner, s[1])

        n, (y, _, rea, fail) = jax.lax.while_loop(cond, body, (0, carry))
        return y, rea & ~fail, n

    return run_ee


def jax_fused(
    y0, i0, prob: BenchProblem, *, early_exit: bool = False, block: int = 100, q: str = "rsqrt"
):
    """jax_fused(y0, i0, prob, early_exit=False, block=100, q="rsqrt") -> PeerResult.

    Hand-fused batched RK4 in plain JAX: one jitted loop over steps, the vector field inlined
    on four (B,) arrays, the input buffers donated. ``early_exit`` runs a ``while_loop`` over
    blocks of ``block`` steps (block divides the step count) that leaves once no trajectory is
    undecided; otherwise a ``fori_loop`` over every step. steps = B x steps executed. q: how
    Q is written (``Q_FORMS``).
    """
    import jax
    import jax.numpy as jnp

    fn = _jax_fused_fn(prob, bool(early_exit), int(block), q)
    y = tuple(jnp.array(y0[k], jnp.float64) for k in range(4))
    y, lab, n = jax.block_until_ready(fn(y, jnp.asarray(i0, jnp.float64)))
    return PeerResult(np.asarray(lab), int(n) * y0.shape[1], np.stack([np.asarray(a) for a in y]))


def jax_fused_step_cost(prob: BenchProblem, lanes: int = 1024) -> dict[str, float]:
    """XLA's cost analysis of one hand-fused RK4 step, per trajectory: flops,
    transcendentals, bytes accessed (``_harness.xla_cost``; the label logic excluded)."""
    import jax.numpy as jnp
    from _harness import xla_cost

    y = tuple(jnp.ones(lanes, jnp.float64) for _ in range(4))
    g = jnp.full(lanes, 0.2, jnp.float64)
    return xla_cost(lambda y, g: _jax_rk4(y, g, prob.consts, prob.dt), y, g, lanes=lanes)


# -- (b) diffrax -----------------------------------------------------------------------------


def _jax_field(prob: BenchProblem, q: str = "rsqrt"):
    """f(t, y, i0) -> dy/dt on one state y (4,), for diffrax (the hand-fused loop's field)."""
    import jax.numpy as jnp

    c = prob.consts

    def f(t, y, g):
        p1, v1, p2, v2 = y[0], y[1], y[2], y[3]
        a1, a2 = _jax_acc(p1, v1, p2, v2, g, c, q)
        return jnp.stack([v1, a1, v2, a2])

    return f


def _diffrax_rk4():
    """Classic RK4 as a diffrax explicit RK (diffrax ships none); no error estimate."""
    import diffrax as dfx

    class RK4(dfx.AbstractERK):
        tableau: ClassVar[dfx.ButcherTableau] = dfx.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        )
        interpolation_cls: ClassVar = dfx.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    return RK4()


@cache
def _diffrax_fn(
    prob: BenchProblem, adaptive: bool, save_dt: float, rtol: float, atol: float, q: str = "rsqrt"
):
    import diffrax as dfx
    import jax
    import jax.numpy as jnp

    n_save = K.n_steps_for(save_dt, prob.t_end)
    ts = jnp.linspace(0.0, prob.t_end, n_save + 1)
    term = dfx.ODETerm(_jax_field(prob, q))
    if adaptive:
        solver = dfx.Tsit5()
        ctrl = dfx.PIDController(rtol=rtol, atol=atol)
        max_steps = 50 * prob.n_steps
    else:
        solver = _diffrax_rk4()
        ctrl = dfx.ConstantStepSize()
        max_steps = prob.n_steps + 16

    def one(y0, g):
        sol = dfx.diffeqsolve(
            term,
            solver,
            t0=0.0,
            t1=prob.t_end,
            dt0=prob.dt,
            y0=y0,
            args=g,
            saveat=dfx.SaveAt(ts=ts),
            stepsize_controller=ctrl,
            max_steps=max_steps,
            throw=False,
        )
        return sol.ys, sol.stats["num_steps"], sol.result == dfx.RESULTS.successful

    return jax.jit(jax.vmap(one))


def _diffrax_run(y0, i0, prob, adaptive, save_dt, rtol, atol, q="rsqrt"):
    import jax
    import jax.numpy as jnp

    fn = _diffrax_fn(prob, adaptive, float(save_dt), float(rtol), float(atol), q)
    ys, nsteps, ok = jax.block_until_ready(fn(jnp.asarray(y0.T), jnp.asarray(i0)))
    ys = np.asarray(ys)  # (B, T, 4)
    lab = labels_from_samples(*(ys[:, :, k].T for k in range(4)), prob) & np.asarray(ok)
    return PeerResult(lab, int(np.asarray(nsteps).sum()), None)


def diffrax_fixed(
    y0, i0, prob: BenchProblem, *, save_dt: float = 0.01, q: str = "rsqrt"
) -> PeerResult:
    """jax.vmap over diffrax.diffeqsolve with classic RK4 at dt; label from P every save_dt;
    q: how Q is written (``Q_FORMS``)."""
    return _diffrax_run(y0, i0, prob, False, save_dt, 0.0, 0.0, q)


def diffrax_adaptive(
    y0, i0, prob: BenchProblem, *, rtol: float = 1e-8, atol: float = 1e-10, save_dt: float = 0.01
) -> PeerResult:
    """jax.vmap over diffrax.diffeqsolve with Tsit5 + PIDController(rtol, atol); steps counts
    the solver's steps (accepted and rejected) summed over trajectories."""
    return _diffrax_run(y0, i0, prob, True, save_dt, rtol, atol)


# -- (c) numba --------------------------------------------------------------------------------


@cache
def _numba_kernels():
    import numba as nb

    @nb.njit(inline="always")
    def acc(p1, v1, p2, v2, g, c):
        W2, c1, c2, ca, cb, km2, ib, ie, W26 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
        A11 = v1 * v1 + W2 * p1 * p1
        A22 = v2 * v2 + W2 * p2 * p2
        A12 = v1 * v2 + W2 * p1 * p2
        Q = A12 / math.sqrt(max(A11 * A22, 4e-300))
        Q = min(max(Q, -1.0), 1.0)
        gq = g * Q
        dv = v1 - v2
        dp = p1 - p2
        f1 = c1 * math.tanh(v1 * ie) + ca * dv + cb * dp - W26 * p1 * p1 * p1
        f1 = f1 + km2 * gq * p1 * math.exp(-(p1 * p1) * ib)
        f2 = c2 * math.tanh(v2 * ie) - ca * dv - cb * dp - W26 * p2 * p2 * p2
        f2 = f2 - km2 * gq * p2 * math.exp(-(p2 * p2) * ib)
        return -W2 * p1 - f1, -W2 * p2 - f2

    @nb.njit(inline="always")
    def rk4(p1, v1, p2, v2, g, c, h):
        hh = 0.5 * h
        a1, b1 = acc(p1, v1, p2, v2, g, c)
        u1, u2 = v1 + hh * a1, v2 + hh * b1
        a2, b2 = acc(p1 + hh * v1, u1, p2 + hh * v2, u2, g, c)
        w1, w2 = v1 + hh * a2, v2 + hh * b2
        a3, b3 = acc(p1 + hh * u1, w1, p2 + hh * u2, w2, g, c)
        z1, z2 = v1 + h * a3, v2 + h * b3
        a4, b4 = acc(p1 + h * w1, z1, p2 + h * w2, z2, g, c)
        s6 = h / 6.0
        return (
            p1 + s6 * (v1 + 2.0 * (u1 + w1) + z1),
            v1 + s6 * (a1 + 2.0 * (a2 + a3) + a4),
            p2 + s6 * (v2 + 2.0 * (u2 + w2) + z2),
            v2 + s6 * (b1 + 2.0 * (b2 + b3) + b4),
        )

    @nb.njit(parallel=True)
    def run(y0, i0, c, th, h, n_steps, early_exit, labels, y_end, steps):
        W2, s_reach, s_hold, e_floor, phi_max = c[0], th[0], th[1], th[2], th[3]
        for j in nb.prange(y0.shape[1]):
            p1, v1, p2, v2 = y0[0, j], y0[1, j], y0[2, j], y0[3, j]
            g = i0[j]
            E2 = v1 * v1 + W2 * p1 * p1 + v2 * v2 + W2 * p2 * p2
            E0 = E2
            ok = abs(p1) <= phi_max and abs(p2) <= phi_max and E2 < math.inf and E2 > 0
            act = ok
            fail = not ok
            rea = ok and (v2 * v2 + W2 * p2 * p2) - (v1 * v1 + W2 * p1 * p1) >= s_reach * E2
            n = 0
            while n < n_steps and (act or not early_exit):
                q1, u1, q2, u2 = rk4(p1, v1, p2, v2, g, c, h)
                n += 1
                if not act:
                    continue
                A11 = u1 * u1 + W2 * q1 * q1
                A22 = u2 * u2 + W2 * q2 * q2
                E2 = A11 + A22
                D = A22 - A11
                if not (abs(q1) <= phi_max and abs(q2) <= phi_max and E2 < math.inf):
                    fail = True
                    act = False
                    continue
                p1, v1, p2, v2 = q1, u1, q2, u2
                if not rea and D >= s_reach * E2:
                    rea = True
                if rea and D < s_hold * E2:
                    fail = True
                    act = False
                elif E2 < e_floor * E0:
                    act = False
            labels[j] = rea and not fail
            y_end[0, j], y_end[1, j], y_end[2, j], y_end[3, j] = p1, v1, p2, v2
            steps[j] = n

    @nb.njit
    def margin(y0, i0, c, th, h, n_steps, window, out):
        """Distance of each verdict from flipping (see ``margins``), serial."""
        W2, s_reach, s_hold, e_floor, phi_max = c[0], th[0], th[1], th[2], th[3]
        for j in range(y0.shape[1]):
            p1, v1, p2, v2 = y0[0, j], y0[1, j], y0[2, j], y0[3, j]
            g = i0[j]
            A11 = v1 * v1 + W2 * p1 * p1
            A22 = v2 * v2 + W2 * p2 * p2
            E0 = A11 + A22
            s = (A22 - A11) / E0
            rea = s >= s_reach
            s_max = s
            s_min_post = s if rea else math.inf
            stop_at = -1
            lost = False
            n = 0
            while n < n_steps and (stop_at < 0 or n < stop_at + window):
                p1, v1, p2, v2 = rk4(p1, v1, p2, v2, g, c, h)
                n += 1
                A11 = v1 * v1 + W2 * p1 * p1
                A22 = v2 * v2 + W2 * p2 * p2
                E = A11 + A22
                s = (A22 - A11) / E
                if not (abs(p1) <= phi_max and abs(p2) <= phi_max and E < math.inf):
                    break
                if stop_at < 0 or not rea:
                    s_max = max(s_max, s)
                if not rea and s >= s_reach:
                    rea = True
                if rea:
                    s_min_post = min(s_min_post, s)
                if stop_at < 0 and ((rea and s < s_hold) or E < e_floor * E0):
                    stop_at = n
                    lost = rea and s < s_hold
            if not rea:
                out[j] = s_reach - s_max
            elif lost:
                out[j] = min(s_hold - s_min_post, s_max - s_reach)
            else:
                out[j] = min(s_min_post - s_hold, s_max - s_reach)

    return run, margin


def _numba_args(prob: BenchProblem):
    c = np.array(prob.consts, np.float64)
    th = np.array([prob.s_reach, prob.s_hold, prob.e_floor, prob.phi_max], np.float64)
    return c, th


def numba_prange(y0, i0, prob: BenchProblem, *, early_exit: bool = True) -> PeerResult:
    """numba_prange(y0, i0, prob, early_exit=True) -> PeerResult.

    @njit(parallel=True), prange over trajectories, scalar RK4 inside, the label streamed;
    each trajectory stops as soon as its verdict is decided (early_exit). Threads: numba's
    pool (NUMBA_NUM_THREADS or numba.set_num_threads).
    """
    run, _ = _numba_kernels()
    B = y0.shape[1]
    c, th = _numba_args(prob)
    labels = np.zeros(B, np.bool_)
    y_end = np.empty((4, B))
    steps = np.zeros(B, np.int64)
    run(
        np.ascontiguousarray(y0, np.float64),
        np.ascontiguousarray(i0, np.float64),
        c,
        th,
        prob.dt,
        prob.n_steps,
        early_exit,
        labels,
        y_end,
        steps,
    )
    return PeerResult(labels, int(steps.sum()), y_end)


def margins(y0, i0, prob: BenchProblem, *, window: int = 20) -> np.ndarray:
    """margins(y0, i0, prob, window=20) -> (B,) distance of each verdict from flipping.

    Not reached: s_reach - max s. Reached and held: min(min s after reach - s_hold,
    max s - s_reach). Lost: min(s_hold - min s after reach, max s - s_reach). The extremes
    run ``window`` steps past the stop, so that a peer stopping a sample later (or earlier)
    is covered. A small margin (say < 1e-3) marks a verdict within a hair of a threshold.
    """
    _, margin = _numba_kernels()
    c, th = _numba_args(prob)
    out = np.empty(y0.shape[1])
    margin(
        np.ascontiguousarray(y0, np.float64),
        np.ascontiguousarray(i0, np.float64),
        c,
        th,
        prob.dt,
        prob.n_steps,
        window,
        out,
    )
    return out


# -- (d) numpy --------------------------------------------------------------------------------


def numpy_vec(y0, i0, prob: BenchProblem, *, early_exit: bool = True) -> PeerResult:
    """numpy_vec(y0, i0, prob, early_exit=True) -> PeerResult.

    RK4 on (B,) numpy arrays (one core); with early_exit the arrays are compacted to the
    undecided trajectories whenever some are decided, so a decided one costs nothing more.
    """
    W2, c1, c2, ca, cb, km2, ib, ie, W26 = prob.consts
    h = prob.dt
    hh, s6 = 0.5 * h, h / 6.0

    def acc(p1, v1, p2, v2, g):
        A11 = v1 * v1 + W2 * p1 * p1
        A22 = v2 * v2 + W2 * p2 * p2
        A12 = v1 * v2 + W2 * p1 * p2
        Q = np.clip(A12 / np.sqrt(np.maximum(A11 * A22, 4e-300)), -1.0, 1.0)
        gq = g * Q
        dv = v1 - v2
        dp = p1 - p2
        f1 = c1 * np.tanh(v1 * ie) + ca * dv + cb * dp - W26 * p1 * p1 * p1
        f1 = f1 + km2 * gq * p1 * np.exp(-(p1 * p1) * ib)
        f2 = c2 * np.tanh(v2 * ie) - ca * dv - cb * dp - W26 * p2 * p2 * p2
        f2 = f2 - km2 * gq * p2 * np.exp(-(p2 * p2) * ib)
        return -W2 * p1 - f1, -W2 * p2 - f2

    y0 = np.asarray(y0, np.float64)
    B = y0.shape[1]
    p1, v1, p2, v2 = (y0[k].copy() for k in range(4))
    g = np.asarray(i0, np.float64).copy()
    A11 = v1 * v1 + W2 * p1 * p1
    A22 = v2 * v2 + W2 * p2 * p2
    E0 = A11 + A22
    ok = (np.abs(p1) <= prob.phi_max) & (np.abs(p2) <= prob.phi_max) & np.isfinite(E0) & (E0 > 0)
    act, fail = ok.copy(), ~ok
    rea = ok & (A22 - A11 >= prob.s_reach * E0)
    labels = np.zeros(B, bool)
    y_end = y0.copy()
    idx = np.arange(B)  # original index of each slot
    steps = 0

    def retire(keep):
        """Write the decided slots to the outputs and drop them from the batch."""
        nonlocal p1, v1, p2, v2, g, E0, act, rea, fail, idx
        gone = ~keep
        labels[idx[gone]] = rea[gone] & ~fail[gone]
        for k, a in enumerate((p1, v1, p2, v2)):
            y_end[k, idx[gone]] = a[gone]
        p1, v1, p2, v2, g, E0, act, rea, fail, idx = (
            a[keep] for a in (p1, v1, p2, v2, g, E0, act, rea, fail, idx)
        )

    if early_exit:
        retire(act)
    for _ in range(prob.n_steps):
        if idx.size == 0:
            break
        steps += idx.size
        a1, b1 = acc(p1, v1, p2, v2, g)
        u1, u2 = v1 + hh * a1, v2 + hh * b1
        a2, b2 = acc(p1 + hh * v1, u1, p2 + hh * v2, u2, g)
        w1, w2 = v1 + hh * a2, v2 + hh * b2
        a3, b3 = acc(p1 + hh * u1, w1, p2 + hh * u2, w2, g)
        z1, z2 = v1 + h * a3, v2 + h * b3
        a4, b4 = acc(p1 + h * w1, z1, p2 + h * w2, z2, g)
        q1 = p1 + s6 * (v1 + 2.0 * (u1 + w1) + z1)
        x1 = v1 + s6 * (a1 + 2.0 * (a2 + a3) + a4)
        q2 = p2 + s6 * (v2 + 2.0 * (u2 + w2) + z2)
        x2 = v2 + s6 * (b1 + 2.0 * (b2 + b3) + b4)
        A11 = x1 * x1 + W2 * q1 * q1
        A22 = x2 * x2 + W2 * q2 * q2
        E2 = A11 + A22
        D = A22 - A11
        ok = (np.abs(q1) <= prob.phi_max) & (np.abs(q2) <= prob.phi_max) & (E2 < np.inf)
        take = act & ok
        rea = rea | (take & (D >= prob.s_reach * E2))
        lost = take & rea & (D < prob.s_hold * E2)
        fail = fail | (act & ~ok) | lost
        p1, v1 = np.where(take, q1, p1), np.where(take, x1, v1)
        p2, v2 = np.where(take, q2, p2), np.where(take, x2, v2)
        act = take & ~lost & ~(E2 < prob.e_floor * E0)
        if early_exit and not act.all():
            retire(act)
    retire(np.zeros(idx.size, bool))
    return PeerResult(labels, steps, y_end)


# -- (e) scipy --------------------------------------------------------------------------------


def scipy_ivp(
    y0,
    i0,
    prob: BenchProblem,
    *,
    method: str = "DOP853",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    save_dt: float = 0.01,
) -> PeerResult:
    """scipy_ivp(y0, i0, prob, method="DOP853", rtol=1e-8, atol=1e-10, save_dt=0.01).

    ``solve_ivp`` per trajectory, the vector field in scalar Python (math), t_eval every
    save_dt, a terminal event at E = e_floor E(0); the label from the samples (plus the event
    state). steps counts the solver's right-hand-side evaluations / stages per step.
    """
    from scipy.integrate import solve_ivp

    W2, c1, c2, ca, cb, km2, ib, ie, W26 = prob.consts
    tanh, exp, sqrt = math.tanh, math.exp, math.sqrt
    n_save = K.n_steps_for(save_dt, prob.t_end)
    t_eval = np.linspace(0.0, prob.t_end, n_save + 1)
    stages = {"DOP853": 12, "RK45": 6, "RK23": 3}.get(method, 1)
    B = y0.shape[1]
    labels = np.zeros(B, bool)
    nfev = 0
    for j in range(B):
        g = float(i0[j])

        def f(t, y, g=g):
            p1, v1, p2, v2 = y
            A11 = v1 * v1 + W2 * p1 * p1
            A22 = v2 * v2 + W2 * p2 * p2
            A12 = v1 * v2 + W2 * p1 * p2
            Q = min(max(A12 / sqrt(max(A11 * A22, 4e-300)), -1.0), 1.0)
            gq = g * Q
            dv = v1 - v2
            dp = p1 - p2
            f1 = c1 * tanh(v1 * ie) + ca * dv + cb * dp - W26 * p1 * p1 * p1
            f1 += km2 * gq * p1 * exp(-(p1 * p1) * ib)
            f2 = c2 * tanh(v2 * ie) - ca * dv - cb * dp - W26 * p2 * p2 * p2
            f2 -= km2 * gq * p2 * exp(-(p2 * p2) * ib)
            return [v1, -W2 * p1 - f1, v2, -W2 * p2 - f2]

        y = [float(v) for v in y0[:, j]]
        E0 = y[1] ** 2 + W2 * y[0] ** 2 + y[3] ** 2 + W2 * y[2] ** 2

        def floor(t, y, E0=E0):
            return y[1] ** 2 + W2 * y[0] ** 2 + y[3] ** 2 + W2 * y[2] ** 2 - prob.e_floor * E0

        floor.terminal = True
        floor.direction = -1
        sol = solve_ivp(
            f,
            (0.0, prob.t_end),
            y,
            method=method,
            t_eval=t_eval,
            rtol=rtol,
            atol=atol,
            events=floor,
        )
        ys = sol.y
        if sol.status == 1 and len(sol.y_events[0]):  # stopped at the floor: the last sample
            ys = np.concatenate([ys, sol.y_events[0][-1][:, None]], axis=1)
        labels[j] = labels_from_samples(*(ys[k][:, None] for k in range(4)), prob)[0] and (
            sol.status >= 0
        )
        nfev += sol.nfev
    return PeerResult(labels, nfev // stages, None)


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
