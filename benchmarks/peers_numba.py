"""The numba peer: ``numba_prange`` (``@njit(parallel=True)``, ``prange`` over trajectories,
scalar RK4 inside, the label streamed, each trajectory leaving as soon as its verdict is
decided) and ``margins`` (how far each verdict is from flipping), on the same kernels."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from peers_problem import BenchProblem, PeerResult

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
