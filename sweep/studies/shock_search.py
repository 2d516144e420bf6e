"""The search of the minimal fatal shock: directions on the sphere of the kick's norm, the
kick's step, and the bisection on the magnitude per direction, all in dense batches.

Rules:

- A kick is an instantaneous change du = (Omega dphi1, dv1, Omega dphi2, dv2) of the state at
  step n_k (``kernels.Kick``, applied inside the integrator); its magnitude is its energy (9),
  |du|^2 / 2 in rad^2 s^-2 with the plant's Omega. A direction u has |u|^2 / 2 = 1, so the
  kick of magnitude m is sqrt(m) u.
- Directions are Philox draws keyed by (shock.seed, the point's grid index, the direction's
  number j): four normal draws normalized (norm = "velocity": the angle components 0), so
  direction j of a point is the same in every chunking, on every worker, for any number of
  directions (the first D of D' > D directions are the D).
- The kicked trajectory's verdict is the sweep's own ``success`` metric of the whole kicked
  trajectory (the config's s_reach, s_hold, e_floor, status), streamed by the same kernels.
- Per direction: the magnitude shock.max first; a direction that survives it is unbroken;
  otherwise shock.min: a direction that fails there is broken at min (lo = 0: the unkicked
  point succeeds, hi = min); otherwise geometric bisection on [min, max] (mid = sqrt(lo hi))
  for shock.bisections steps, so the bracket (lo survives, hi fails, both simulated) has
  hi / lo <= (max / min)^(2^-bisections) (``ShockSection.ratio``).

This module imports no JAX at import time: the evaluation loads ``sweep.engine.batch``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import kernels as K

from ..config import Config, ShockSection, samples_of
from ..engine.records import Records

#: lanes of an early-exit block in a search's batches: the live lanes are packed first, so a
#: narrow block lets the dead tail of a bisection step cost nothing (never changes a value)
BLOCK = 64


def settings(cfg: Config) -> ShockSection:
    """The config's [shock], or its defaults."""
    return cfg.shock if cfg.shock is not None else ShockSection()


def directions(seed: int, index: np.ndarray, n_dirs: int, norm: str = "energy") -> np.ndarray:
    """directions(seed, index, n_dirs, norm="energy") -> u of shape (4, n, n_dirs): unit
    directions (|u|^2 / 2 = 1) in energy coordinates, direction j of point index[i] keyed by
    (seed, index[i], j) alone."""
    k0, k1 = K.seed_words(seed)
    idx, j = np.broadcast_arrays(
        np.asarray(index, np.uint32)[:, None], np.arange(n_dirs, dtype=np.uint32)[None, :]
    )
    zero = np.zeros_like(idx)
    z = []
    for stream in (K.STREAM_SHOCK, K.STREAM_SHOCK + 1):
        c1 = np.full_like(idx, stream)
        z.extend(K.normal_pair(K.philox4x32((j, c1, zero, idx), (k0, k1), np), np))
    z = np.stack(z)
    if norm == "velocity":
        z[0] = 0.0
        z[2] = 0.0
    return np.sqrt(2.0) * z / np.sqrt(np.sum(z * z, axis=0))


def kick_steps(cfg: Config, t_reach: np.ndarray) -> np.ndarray:
    """kick_steps(cfg, t_reach) -> int64 step numbers n_k of the kicks (shock.at rounded to
    the model's step grid, at least 1); -1 where t_reach is missing for a relative time."""
    sh = settings(cfg)
    dt = cfg.model_dt
    after = sh.after_reach
    t_reach = np.asarray(t_reach, np.float64)
    t_k = t_reach + after if after is not None else np.full(t_reach.shape, float(sh.at))
    steps = np.rint(np.where(np.isfinite(t_k), t_k, -dt) / dt).astype(np.int64)
    return np.where(np.isfinite(t_k), np.maximum(steps, 1), -1)


@dataclass
class Brackets:
    """Per (point, direction[, sample]): lo (the largest magnitude simulated to survive),
    hi (the smallest simulated to fail; NaN where unbroken), broken (hi is finite), and
    the trajectory-steps the search took."""

    lo: np.ndarray
    hi: np.ndarray
    broken: np.ndarray
    steps: int = 0


def _lanes(points: dict[str, np.ndarray], n_dirs: int) -> dict[str, np.ndarray]:
    return {k: np.repeat(np.asarray(v, np.float64), n_dirs) for k, v in points.items()}


def evaluate_kicked(cfg: Config, lanes, kick: K.Kick, width: int, records: Records | None):
    """evaluate_kicked(cfg, lanes, kick, width, records) -> (metrics, steps): the kicked
    lanes' metrics ((L,) each, (L, samples) with [uncertainty]) and their trajectory-steps;
    the batch padded to ``width`` lanes with dead lanes (E0 = NaN), so every call of a run
    (the unkicked one included: kick step 0 never kicks) compiles one program of one shape."""
    from ..engine.batch import evaluate_points  # JAX: on the worker only

    pts, index = lanes
    L = len(pts["E0"])
    pad = width - L
    full = {}
    for k, v in pts.items():
        fill = np.nan if k == "E0" else (v[-1] if L else 0.0)
        full[k] = np.concatenate([v, np.full(pad, fill)])
    S = samples_of(cfg)
    step = np.asarray(kick.step, np.int64).reshape(L, -1)
    du = np.asarray(kick.du, np.float64).reshape(4, L, -1)
    step = np.concatenate([np.broadcast_to(step, (L, S)), np.zeros((pad, S), np.int64)])
    du = np.concatenate([np.broadcast_to(du, (4, L, S)), np.zeros((4, pad, S))], axis=1)
    idx = np.concatenate([np.asarray(index, np.uint32), np.zeros(pad, np.uint32)])
    out = evaluate_points(
        cfg, full, records=records, index=idx, kick=K.Kick(step, du),
        early_exit=cfg.integrator.early_exit, block_lanes=min(BLOCK, width),
    )  # fmt: skip
    out = {k: np.asarray(v)[:L] for k, v in out.items()}
    t_stop = np.asarray(out["t_stop"], np.float64)
    return out, int(np.rint(np.nan_to_num(t_stop) / cfg.model_dt).sum())


def bisect(cfg: Config, points, index, step, units, *, live, width=None, records=None):
    """bisect(cfg, points, index, step, units, *, live, width=None, records=None) ->
    Brackets of shape (n, D) (with [uncertainty]: (n, D, samples)).

    Parameters
    ----------
    points : dict of str to numpy.ndarray
        (n,) values of every grid dimension.
    index : numpy.ndarray
        (n,) grid indices (what keys the rigs' draws).
    step : numpy.ndarray
        The kick's step number, (n,) or (n, samples).
    units : numpy.ndarray
        (4, n, D) unit directions.
    live : numpy.ndarray of bool
        (n,) or (n, samples): where to search (elsewhere lo = hi = NaN, broken false).
    width : int, optional
        The lanes of every batch (default n D): at least n D.
    """
    sh = settings(cfg)
    n, D = units.shape[1], units.shape[2]
    S = samples_of(cfg) if cfg.uncertainty is not None else 1
    shape = (n * D, S)
    live = np.broadcast_to(np.asarray(live, bool).reshape(n, -1), (n, S))
    step = np.broadcast_to(np.asarray(step, np.int64).reshape(n, -1), (n, S))
    live_l = np.repeat(live, D, axis=0)
    step_l = np.repeat(step, D, axis=0)
    u_l = units.reshape(4, n * D, 1)
    lanes = (_lanes(points, D), np.repeat(np.asarray(index, np.uint32), D))
    width = max(width or n * D, 1)
    steps = 0

    def fails(mag, need):
        """The lanes' verdict under the kick of magnitude mag (L, S), computed where any
        sample needs it (lanes are packed densely, the others dead)."""
        nonlocal steps
        rows = np.flatnonzero(need.any(axis=1))
        out = np.zeros(shape, bool)
        for start in range(0, len(rows), width):
            sel = rows[start : start + width]
            pts = {k: v[sel] for k, v in lanes[0].items()}
            kick = K.Kick(np.where(need[sel], step_l[sel], 0), np.sqrt(mag[sel]) * u_l[:, sel])
            got, s = evaluate_kicked(cfg, (pts, lanes[1][sel]), kick, width, records)
            ok = np.asarray(got["success"]).astype(bool)
            steps += s
            out[sel] = ~ok.reshape(len(sel), S)
        return out & need

    top = np.full(shape, float(sh.max))
    broken = fails(top, live_l)
    floor = fails(np.full(shape, float(sh.min)), broken)
    lo = np.where(live_l, np.where(broken & ~floor, sh.min, 0.0), np.nan)
    hi = np.where(broken, np.where(floor, sh.min, sh.max), np.nan)
    search = broken & ~floor
    for _ in range(sh.bisections):
        mid = np.sqrt(np.where(search, lo * hi, 1.0))
        f = fails(mid, search)
        hi = np.where(search & f, mid, hi)
        lo = np.where(search & ~f, mid, lo)

    def back(a):
        a = a.reshape(n, D, S)
        return a[..., 0] if cfg.uncertainty is None else a

    return Brackets(back(lo), back(hi), back(broken), steps)


def summarize(br: Brackets, units: np.ndarray, quantile: float) -> dict[str, np.ndarray]:
    """summarize(br, units, quantile) -> per point (and sample): shock_min (the smallest
    failing magnitude over the directions), shock_survived (the fragile direction's largest
    surviving one), shock_quantile (the ``quantile`` of the fatal magnitudes, unbroken
    directions counted as infinite; NaN where it is infinite), shock_broken (share of the
    directions broken by shock.max), shock_direction (the fragile direction's number) and
    fragile_u (4, ...) (its unit vector)."""
    sample = br.hi.ndim == 3
    hi = br.hi if sample else br.hi[..., None]
    lo = br.lo if sample else br.lo[..., None]
    broken = br.broken if sample else br.broken[..., None]
    fatal = np.where(broken, hi, np.inf)  # (n, D, S)
    D = fatal.shape[1]
    j = np.argmin(fatal, axis=1)  # (n, S)
    pick = np.take_along_axis
    m_min = pick(fatal, j[:, None], axis=1)[:, 0]
    survived = pick(lo, j[:, None], axis=1)[:, 0]
    k = max(int(np.ceil(quantile * D)) - 1, 0)
    q = np.sort(fatal, axis=1)[:, k]
    any_broken = broken.any(axis=1)
    u = np.moveaxis(units, 0, -1)  # (n, D, 4)
    u_frag = np.stack([pick(u[..., c], j, axis=1) for c in range(4)])  # (4, n, S)
    out = {
        "shock_min": np.where(any_broken, m_min, np.nan),
        "shock_survived": np.where(any_broken, survived, np.nan),
        "shock_quantile": np.where(np.isfinite(q), q, np.nan),
        "shock_broken": broken.mean(axis=1),
        "shock_direction": np.where(any_broken, j, -1).astype(np.int32),
        "fragile_u": np.where(any_broken[None], u_frag, np.nan),
    }
    if not sample:
        out = {k: v[..., 0] for k, v in out.items()}
    return out


# -- one point: the (v1, v2) plane and the kicked time series ---------------------------------

#: the polar picture's directions: angles of (dv1, dv2) in the velocity plane
POLAR_DIRECTIONS = 72


def polar_search(cfg: Config, values: dict[str, float], n_dirs: int = POLAR_DIRECTIONS):
    """polar_search(cfg, values, n_dirs) -> (theta (D,), Brackets of (1, D), step n_k): the
    bisection at one point (its nominal rig) for velocity kicks (0, cos theta, 0, sin theta)
    sqrt(2 m)."""
    from ..engine.batch import evaluate_points  # JAX: loaded when called

    cfg = cfg if cfg.uncertainty is None else cfg.model_copy(update={"uncertainty": None})
    pts = {k: np.asarray([v], np.float64) for k, v in values.items()}
    index = np.zeros(1, np.uint32)
    base = evaluate_points(cfg, pts, index=index)
    if not bool(np.asarray(base["success"]).reshape(-1)[0]):
        raise ValueError(f"the point {values} does not succeed: no shock to search")
    step = kick_steps(cfg, np.asarray(base["t_reach"], np.float64).reshape(1))
    theta = np.linspace(0.0, 2.0 * np.pi, n_dirs, endpoint=False)
    zero = np.zeros_like(theta)
    units = np.sqrt(2.0) * np.stack([zero, np.cos(theta), zero, np.sin(theta)])[:, None, :]
    br = bisect(cfg, pts, index, step, units, live=np.ones(1, bool))
    return theta, br, int(step[0])


def kicked_series(cfg: Config, values: dict[str, float], step: int, du):
    """kicked_series(cfg, values, step, du) -> the time series (``kernels.trajectory_series``)
    of the point's trajectory kicked by du (4,) at step ``step`` (nominal rig, ideal loop);
    du = 0: the unkicked one."""
    from ..engine.batch import Problem, gains, rig_params  # JAX: loaded when called

    prob = Problem.from_config(cfg)
    pts = {k: np.asarray(v, np.float64) for k, v in values.items()}
    params = K.model_params(rig_params(cfg, pts), cfg.model.friction_eps)
    g = gains(cfg, pts, prob.controller.law)
    y0 = prob.model.from_epd(pts["E0"], pts["P0"], pts["Delta0"], params)
    kick = K.Kick(np.int32(step), np.asarray(du, np.float64))
    save = K.SaveAt(dt=cfg.simulate.save_dt)
    traj = K.integrate_trajectory(prob.spec, y0, K.Inputs(params, g, None, kick), save=save)
    return K.trajectory_series(prob.spec, traj, K.Inputs(params, g))
