"""The minimal fatal shock's pictures: the map over two dimensions of a shock store, and for
one point the polar picture of the fatal magnitude against the kick's direction in the (v1,
v2) plane and the before/after time history of the fragile direction's kick.

The one-point pictures integrate in this process (as `sweep simulate` does), with the nominal
rig and the ideal loop of the config; the kicked trajectories' verdicts come from the same
bisection (``sweep.studies.shock_search``) as the store's.
"""

from __future__ import annotations

import numpy as np

import kernels as K

from ..config import Config
from ..studies.shock_search import bisect, kick_steps, settings
from .labels import axis_label

#: the polar picture's directions: angles of (dv1, dv2) in the velocity plane
POLAR_DIRECTIONS = 72


def shock_map(ds, x: str = "i0", y: str = "eta", var: str = "shock_min"):
    """shock_map(ds, x, y, var) -> 2-D DataArray (y, x): the median of ``var`` over every
    other dimension (and sample), over the searched points (shock_status broken, unbroken
    or broken at min; NaN where a cell has none)."""
    import warnings

    st = ds["shock_status"]
    da = ds[var].where((st == 0) | (st == 1) | (st == 4))
    others = [d for d in da.dims if d not in (x, y)]
    with warnings.catch_warnings():  # a cell without searched points is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return da.median(others, skipna=True).transpose(y, x).compute()


def shock_map_figure(ds, x: str = "i0", y: str = "eta", var: str = "shock_min"):
    """shock_map_figure(ds, x="i0", y="eta", var="shock_min") -> Figure: per (x, y) cell the
    median minimal fatal shock over the searched points and, beside it, the median coil
    energy of their unkicked trajectories (the price of that tolerance); each cell's value
    written in it, its number of searched points under it."""
    import matplotlib.pyplot as plt

    st = ds["shock_status"]
    searched = ((st == 0) | (st == 1) | (st == 4)).sum([d for d in st.dims if d not in (x, y)])
    count = np.asarray(searched.transpose(y, x), int)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    for ax, name, label, cmap in (
        (axes[0], var, f"median {var} (rad$^2$ s$^{{-2}}$)", "viridis"),
        (axes[1], "coil_energy", "median coil energy, unkicked (J)", "magma"),
    ):
        data = np.asarray(shock_map(ds, x, y, name), float)
        img = ax.imshow(data, origin="lower", aspect="auto", cmap=cmap)
        fig.colorbar(img, ax=ax, label=label)
        ax.set_xticks(range(ds.sizes[x]), [f"{v:g}" for v in ds[x].values])
        ax.set_yticks(range(ds.sizes[y]), [f"{v:g}" for v in ds[y].values])
        ax.set_xlabel(axis_label(ds, x))
        ax.set_ylabel(axis_label(ds, y))
        lo, hi = np.nanmin(data), np.nanmax(data)
        for (i, j), v in np.ndenumerate(data):
            if np.isfinite(v):
                dark = v < lo + 0.6 * (hi - lo)
                ax.text(j, i, f"{v:.3g}\n(n={count[i, j]})", ha="center", va="center",
                        color="w" if dark else "k", fontsize=7)  # fmt: skip
    a = ds.attrs
    fig.suptitle(
        f"Minimal fatal shock ({a.get('control_law')}): kick at {a.get('shock_at')}, "
        f"{a.get('shock_norm')} norm, {a.get('shock_directions')} directions, "
        f"{a.get('shock_floor'):g} to {a.get('shock_max'):g} rad$^2$ s$^{{-2}}$; "
        "blank: no successful point to kick"
    )
    return fig


def polar_search(cfg: Config, values: dict[str, float], n_dirs: int = POLAR_DIRECTIONS):
    """polar_search(cfg, values, n_dirs) -> (theta (D,), Brackets of (1, D), step n_k): the
    bisection at one point for velocity kicks (0, cos theta, 0, sin theta) sqrt(2 m)."""
    from ..engine.batch import evaluate_points

    pts = {k: np.asarray([v], np.float64) for k, v in values.items()}
    index = np.zeros(1, np.uint32)
    base = evaluate_points(cfg, pts, index=index)
    if not bool(np.asarray(base["success"]).reshape(-1)[0]):
        raise ValueError(f"the point {values} does not succeed: no shock to search")
    step = kick_steps(cfg, np.asarray(base["t_reach"], np.float64).reshape(1))
    theta = np.linspace(0.0, 2.0 * np.pi, n_dirs, endpoint=False)
    units = (
        np.sqrt(2.0)
        * np.stack([np.zeros_like(theta), np.cos(theta), np.zeros_like(theta), np.sin(theta)])[
            :, None, :
        ]
    )
    nominal = cfg if cfg.uncertainty is None else cfg.model_copy(update={"uncertainty": None})
    br = bisect(nominal, pts, index, step, units, live=np.ones(1, bool))
    return theta, br, int(step[0])


def polar_figure(theta, br, cfg: Config, title: str = ""):
    """polar_figure(theta, br, cfg, title) -> Figure: the fatal magnitude against the kick's
    direction in the (v1, v2) plane; unbroken directions drawn at shock.max, hollow."""
    import matplotlib.pyplot as plt

    sh = settings(cfg)
    hi, broken = br.hi[0], br.broken[0]
    fig = plt.figure(figsize=(5.6, 5.6), constrained_layout=True)
    ax = fig.add_subplot(projection="polar")
    closed = np.append(theta, theta[:1])
    r = np.where(broken, hi, np.nan)
    ax.plot(closed, np.append(r, r[:1]), "-o", ms=3, label="fatal kick energy")
    if (~broken).any():
        ax.plot(theta[~broken], np.full((~broken).sum(), sh.max), "o", mfc="none",
                label=f"unbroken up to {sh.max:g}")  # fmt: skip
    if broken.any():
        j = int(np.nanargmin(r))
        ax.plot([theta[j]], [r[j]], "r*", ms=14, label=f"fragile: {r[j]:.3g} rad$^2$ s$^{{-2}}$")
    ax.set_xlabel("direction of (dv1, dv2): 0 = +v1, 90 deg = +v2")
    ax.legend(loc="lower left", bbox_to_anchor=(-0.1, -0.12), fontsize=8)
    ax.set_title(title or "fatal kick energy (rad$^2$ s$^{-2}$) by direction", fontsize=10)
    return fig


def kicked_series(cfg: Config, values: dict[str, float], step: int, du):
    """kicked_series(cfg, values, step, du) -> the time series (``kernels.trajectory_series``)
    of the point's trajectory kicked by du (4,) at step ``step`` (nominal rig, ideal loop);
    du = 0: the unkicked one."""
    from ..engine.batch import Problem, gains, rig_params

    prob = Problem.from_config(cfg)
    pts = {k: np.asarray(v, np.float64) for k, v in values.items()}
    params = K.model_params(rig_params(cfg, pts), cfg.model.friction_eps)
    g = gains(cfg, pts, prob.controller.law)
    y0 = prob.model.from_epd(pts["E0"], pts["P0"], pts["Delta0"], params)
    kick = K.Kick(np.int32(step), np.asarray(du, np.float64))
    save = K.SaveAt(dt=cfg.simulate.save_dt)
    traj = K.integrate_trajectory(prob.spec, y0, K.Inputs(params, g, None, kick), save=save)
    return K.trajectory_series(prob.spec, traj, K.Inputs(params, g))


def history_figure(cfg: Config, values: dict[str, float], theta, br, step: int):
    """history_figure(cfg, values, theta, br, step) -> Figure: s(t) and E(t) of the point
    unkicked and kicked in the fragile direction of the polar search, just below (survives)
    and just above (fails) the fatal magnitude."""
    import matplotlib.pyplot as plt

    hi, lo, broken = br.hi[0], br.lo[0], br.broken[0]
    if not broken.any():
        raise ValueError("no direction breaks the point up to shock.max: no fatal kick to show")
    j = int(np.nanargmin(np.where(broken, hi, np.nan)))
    u = np.sqrt(2.0) * np.array([0.0, np.cos(theta[j]), 0.0, np.sin(theta[j])])
    sign = 1.0 if cfg.control.target == 1 else -1.0
    t_k = step * cfg.model_dt
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    cases = (
        ("no kick", 0.0, "0.5"),
        (f"kick {lo[j]:.4g} rad$^2$ s$^{{-2}}$ (survives)", lo[j], "tab:blue"),
        (f"kick {hi[j]:.4g} rad$^2$ s$^{{-2}}$ (fails)", hi[j], "tab:red"),
    )
    for label, mag, color in cases:
        s = kicked_series(cfg, values, step, np.sqrt(mag) * u)
        t = np.arange(len(s["P"])) * cfg.simulate.save_dt
        a1.plot(t, sign * s["P"], color=color, label=label, lw=1)
        a2.plot(t, s["E"], color=color, lw=1)
    for ax in (a1, a2):
        ax.axvline(t_k, color="k", ls=":", lw=0.8)
    a1.axhline(cfg.success.s_hold, color="k", ls="--", lw=0.8, label="s_hold")
    a1.set_ylabel("share on the target s")
    a2.set_ylabel("E (rad$^2$ s$^{-2}$)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=8)
    a1.set_title(
        f"fragile direction {np.rad2deg(theta[j]):.0f} deg in (v1, v2), kick at t = {t_k:g} s"
    )
    return fig
