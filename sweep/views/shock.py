"""The minimal fatal shock's pictures: the map over two dimensions of a shock store, and for
one point the polar picture of the fatal magnitude against the kick's direction in the (v1,
v2) plane and the before/after time history of the fragile direction's kick.

The one-point pictures draw what ``sweep.studies.shock_search.polar_search`` and
``kicked_series`` compute (in the process, as `sweep simulate` does: the nominal rig, the
ideal loop, the store's bisection).
"""

from __future__ import annotations

import numpy as np

from .labels import axis_label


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
        from matplotlib.colors import LogNorm

        data = np.asarray(shock_map(ds, x, y, name), float)
        positive = data[np.isfinite(data) & (data > 0)]
        norm = LogNorm(positive.min(), positive.max()) if name == var and positive.size else None
        img = ax.imshow(data, origin="lower", aspect="auto", cmap=cmap, norm=norm)
        fig.colorbar(img, ax=ax, label=label)
        ax.set_xticks(range(ds.sizes[x]), [f"{v:g}" for v in ds[x].values])
        ax.set_yticks(range(ds.sizes[y]), [f"{v:g}" for v in ds[y].values])
        ax.set_xlabel(axis_label(ds, x))
        ax.set_ylabel(axis_label(ds, y))
        for (i, j), v in np.ndenumerate(data):
            if np.isfinite(v):
                dark = img.norm(v) < 0.6
                ax.text(j, i, f"{v:.3g}\n(n={count[i, j]})", ha="center", va="center",
                        color="w" if dark else "k", fontsize=7)  # fmt: skip
    a = ds.attrs
    fig.suptitle(
        f"Minimal fatal shock ({a.get('control_law')}): kick at {a.get('shock_at')}, "
        f"{a.get('shock_norm')} norm, {a.get('shock_directions')} directions, "
        f"{a.get('shock_floor'):g} to {a.get('shock_max'):g} rad$^2$ s$^{{-2}}$\n"
        "median over the searched points of each cell (n of them); blank: none to kick",
        fontsize=10,
    )
    return fig


def polar_figure(theta, br, top: float, title: str = ""):
    """polar_figure(theta, br, top, title) -> Figure: the fatal magnitude (``br``: Brackets of
    one point) against the kick's direction theta in the (v1, v2) plane; unbroken directions
    drawn hollow at ``top`` (shock.max)."""
    import matplotlib.pyplot as plt

    hi, broken = br.hi[0], br.broken[0]
    fig = plt.figure(figsize=(6.0, 6.4), constrained_layout=True)
    ax = fig.add_subplot(projection="polar")
    closed = np.append(theta, theta[:1])
    r = np.where(broken, hi, np.nan)
    ax.plot(closed, np.append(r, r[:1]), "-o", ms=3, label="fatal kick energy")
    if (~broken).any():
        ax.plot(theta[~broken], np.full((~broken).sum(), top), "o", mfc="none",
                label=f"unbroken up to {top:g}")  # fmt: skip
    if broken.any():
        j = int(np.nanargmin(r))
        ax.plot([theta[j]], [r[j]], "r*", ms=14, label=f"fragile: {r[j]:.3g} rad$^2$ s$^{{-2}}$")
    ax.legend(loc="upper left", bbox_to_anchor=(-0.12, 1.12), fontsize=8)
    head = "fatal kick energy (rad$^2$ s$^{-2}$) by direction of (dv1, dv2): 0 = +v1, 90 = +v2"
    fig.suptitle(f"{head}\n{title}" if title else head, fontsize=9)
    return fig


def history_figure(cases, t_kick: float, s_hold: float, sign: float, title: str = ""):
    """history_figure(cases, t_kick, s_hold, sign, title) -> Figure: s(t) = sign P(t) and
    E(t) of each case, ``cases`` = [(label, color, series)] with series the time series of
    ``kernels.trajectory_series`` plus its times ``t``; the kick time and s_hold marked."""
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for label, color, s in cases:
        a1.plot(s["t"], sign * s["P"], color=color, label=label, lw=1)
        a2.plot(s["t"], s["E"], color=color, lw=1)
    for ax in (a1, a2):
        ax.axvline(t_kick, color="k", ls=":", lw=0.8)
    a1.axhline(s_hold, color="k", ls="--", lw=0.8, label="s_hold")
    a1.set_ylabel("share on the target s")
    a2.set_ylabel("E (rad$^2$ s$^{-2}$)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=8)
    a1.set_title(title, fontsize=10)
    return fig
