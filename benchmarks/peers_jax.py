"""The JAX peers: (a) ``jax_fused``, one jitted loop with the vector field inlined on four (B,)
arrays (a ``fori_loop``, or an early-exit ``while_loop`` over blocks of steps); (b)
``diffrax_fixed`` / ``diffrax_adaptive``, ``jax.vmap`` over ``diffrax.diffeqsolve`` (classic RK4
at a constant step, or Tsit5 with a PID controller), the label from P saved on a grid."""

from __future__ import annotations

from functools import cache, partial
from typing import ClassVar  # ClassVar: module level, for dataclass fields

import numpy as np
from peers_problem import BenchProblem, PeerResult, labels_from_samples

import kernels as K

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
