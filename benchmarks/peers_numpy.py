"""The NumPy-stack peers: ``numpy_vec`` (RK4 on (B,) arrays, the batch compacted to the
undecided trajectories) and ``scipy_ivp`` (``solve_ivp`` per trajectory, t_eval on a grid, a
terminal event at the energy floor)."""

from __future__ import annotations

import math

import numpy as np
from peers_problem import BenchProblem, PeerResult, labels_from_samples

import kernels as K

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
