"""The paper's analysis figures: phase portraits of (17) in the (Delta, P) plane (Fig. 6,
`sweep portrait`), the equilibrium classification over the currents (Fig. 4,
`sweep stability`), and the comparison panels of `sweep reproduce`.

The physics (stationary points and their types, eigenfrequencies (5), critical currents,
frozen-E flows, the linearized (20)-(21)) is computed in ``kernels``; this module only draws.
Text helpers (units, labels, angle ticks) are ``sweep.views.plots``'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

import kernels as K

from .labels import pi_axis, value_text, with_units

# -- phase portraits (Fig. 6) ----------------------------------------------------------------

_POINT_STYLE = {
    "saddle": {"marker": "X", "color": "tab:red", "mfc": "tab:red", "ms": 10},
    "centre": {"marker": "o", "color": "tab:blue", "mfc": "white", "ms": 9, "mew": 2},
    "stable focus": {"marker": "o", "color": "k", "mfc": "k", "ms": 9},
    "unstable focus": {"marker": "o", "color": "k", "mfc": "white", "ms": 9, "mew": 1.8},
    "stable node": {"marker": "s", "color": "k", "mfc": "k", "ms": 8},
    "unstable node": {"marker": "s", "color": "k", "mfc": "white", "ms": 8, "mew": 1.8},
    "degenerate": {"marker": "D", "color": "tab:purple", "mfc": "tab:purple", "ms": 8},
}


@dataclass(frozen=True)
class Portrait:
    """One cross-section of (17): frozen E (rad^2/s^2), constant currents i1, i2 (A), the
    parameters and the stationary points found (``kernels.stationary_points``)."""

    E: float
    i1: float
    i2: float
    params: K.ModelParams
    points: tuple
    label: str = ""
    conservative: bool = False

    @classmethod
    def compute(
        cls,
        E: float,
        params: K.ModelParams,
        i1: float,
        i2: float,
        *,
        label: str = "",
        conservative: bool = False,
    ) -> Portrait:
        """Portrait.compute(E, params, i1, i2, *, label, conservative=False): the points of
        (17) (without dissipation when ``conservative``)."""
        p = K.conservative(params) if conservative else params
        pts = K.stationary_points(E, p, i1, i2)
        return cls(E, i1, i2, p, pts, label, conservative)

    @property
    def currents_text(self) -> str:
        return f"i1 = {value_text(self.i1, 'A')}, i2 = {value_text(self.i2, 'A')}"


#: the Delta window of the portraits: inphase (0) and antiphase (pi) both inside
DELTA_WINDOW = (-0.5 * math.pi, 1.5 * math.pi)


def _in_window(d: float) -> float:
    lo = DELTA_WINDOW[0]
    return lo + (d - lo) % (2.0 * math.pi)


def draw_portrait(ax, portrait: Portrait, *, legend: bool = True, density: float = 1.3) -> None:
    """draw_portrait(ax, portrait) -> None: streamlines of the frozen-E field of (17) over
    Delta in DELTA_WINDOW ([-pi/2, 3pi/2]: inphase 0 and antiphase pi inside) and P in
    (-1, 1), the stationary points marked by type (legend: type and count)."""
    D = np.linspace(*DELTA_WINDOW, 181)
    P = np.linspace(-0.995, 0.995, 161)
    DD, PP = np.meshgrid(D, P)
    dD, dP = (
        np.asarray(v)
        for v in K.portrait_field(DD, PP, portrait.E, portrait.params, portrait.i1, portrait.i2)
    )
    ax.streamplot(D, P, dD, dP, density=density, color="0.45", linewidth=0.6, arrowsize=0.8)
    seen: dict[str, int] = {}
    for q in portrait.points:
        style = _POINT_STYLE.get(q.label, _POINT_STYLE["degenerate"])
        ax.plot(_in_window(q.Delta), q.P, ls="", zorder=5, clip_on=False, **style)
        seen[q.label] = seen.get(q.label, 0) + 1
    ax.set_xlim(*DELTA_WINDOW)
    ax.set_ylim(-1.0, 1.0)
    pi_axis(ax.xaxis)
    ax.set_xlabel(with_units("Delta: phase shift", "rad"))
    ax.set_ylabel("P: energy distribution")
    if legend and seen:
        ax.legend(
            handles=point_handles(seen),
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            fontsize="small",
            frameon=False,
        )


def point_handles(seen: dict[str, int]) -> list[Line2D]:
    """Legend handles of the stationary point types drawn: "type (count)"."""
    return [
        Line2D([], [], ls="", label=f"{k} ({n})", **_POINT_STYLE.get(k, _POINT_STYLE["degenerate"]))
        for k, n in seen.items()
    ]


def _points_text(portrait: Portrait) -> str:
    if not portrait.points:
        return "no stationary point: running phase"
    n = len(portrait.points)
    return f"{n} stationary point{'s' if n > 1 else ''}"


def portrait_figure(portrait: Portrait, *, magnets: str = "") -> Figure:
    """portrait_figure(portrait, *, magnets="") -> Figure: one phase portrait of (17) with a
    table of its stationary points (position and type) beside it."""
    fig = Figure(figsize=(10.5, 5.6), layout="constrained")
    gs = fig.add_gridspec(1, 2, width_ratios=(2.2, 1.0))
    ax = fig.add_subplot(gs[0, 0])
    draw_portrait(ax, portrait, legend=False)
    side = fig.add_subplot(gs[0, 1])
    side.axis("off")
    seen: dict[str, int] = {}
    for q in portrait.points:
        seen[q.label] = seen.get(q.label, 0) + 1
    if seen:
        side.legend(
            handles=point_handles(seen),
            loc="lower left",
            fontsize="small",
            frameon=False,
            title="type (count)",
        )
    lines = ["stationary points (Delta, P): type"]
    for q in portrait.points:
        ev = ", ".join(_complex_text(v) for v in q.eigenvalues)
        lines.append(f"({q.Delta:+.4f}, {q.P:+.4f}): {q.label}\n    eigenvalues {ev} s$^{{-1}}$")
    if not portrait.points:
        lines.append("none: the phase runs (no equilibrium\nof the frozen-E flow)")
    side.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", fontsize="small", family="monospace")
    damping = "without dissipation" if portrait.conservative else "with dissipation"
    mags = f", {magnets} magnets" if magnets else ""
    fig.suptitle(
        f"averaged model (17) at frozen E = {value_text(portrait.E, 'rad2 s-2')}, "
        f"{portrait.currents_text}\n{damping}{mags}: {_points_text(portrait)}",
        fontsize="medium",
    )
    return fig


def _complex_text(v: complex) -> str:
    if abs(v.imag) < 1e-12:
        return f"{v.real:+.3g}"
    return f"{v.real:+.3g}{v.imag:+.3g}i"


def portraits_figure(portraits: Sequence[Portrait], *, title: str = "", cols: int = 3) -> Figure:
    """portraits_figure(portraits, *, title, cols=3) -> Figure: a grid of phase portraits,
    each titled by its label, currents and number of stationary points."""
    rows = math.ceil(len(portraits) / cols)
    fig = Figure(figsize=(5.0 * cols, 4.4 * rows + 0.6), layout="constrained")
    axs = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axs[len(portraits) :]:
        ax.remove()
    for ax, pt in zip(axs, portraits, strict=False):
        draw_portrait(ax, pt, density=1.0)
        ax.set_title(f"{pt.label}{pt.currents_text}\n{_points_text(pt)}", fontsize="small")
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


# -- equilibrium classification (Fig. 4) -------------------------------------------------------

#: minimum, saddle, maximum: Fig. 4's blues, and a warm colour for the maximum (white reads
#: as missing data)
_REGION_COLOURS = ("#1f3d7a", "#9ecae1", "#f4a582")


def stability_figure(
    params: K.ModelParams,
    *,
    i_max: float | None = None,
    n: int = 401,
    insets: bool = True,
    magnets: str = "",
) -> Figure:
    """stability_figure(params, *, i_max=None, n=401, insets=True, magnets="") -> Figure: the
    type of the equilibrium phi1 = phi2 = 0 over the (i1, i2) plane from the eigenfrequencies
    (5) (minimum dark blue, saddle light blue as the paper's Fig. 4, maximum salmon), the
    curves where a frequency (5) vanishes, the critical currents, and level lines of the
    potential (4) at an ``insets`` x ``insets`` lattice of currents.

    ``i_max`` (A) bounds both axes (default 2.5 x the asymptote of the minimum region)."""
    crit = {k: float(v) for k, v in K.critical_currents(params).items()}
    i_max = float(i_max) if i_max else 2.5 * crit["asymptote"]
    i = np.linspace(-i_max, i_max, n)
    I1, I2 = np.meshgrid(i, i)
    kind = np.asarray(K.classify_equilibrium(params, I1, I2))
    w1, w2 = (np.asarray(v) for v in K.eigenfrequencies_squared(params, I1, I2))
    fig = Figure(figsize=(8.0, 8.4), layout="constrained")
    ax = fig.add_subplot()
    cmap = ListedColormap(_REGION_COLOURS)
    ax.pcolormesh(i, i, kind, cmap=cmap, vmin=-0.5, vmax=2.5, shading="nearest")
    ax.contour(i, i, w1, levels=[0.0], colors="tab:orange", linewidths=1.6)
    ax.contour(i, i, w2, levels=[0.0], colors="tab:red", linewidths=1.6, linestyles="--")
    a = crit["asymptote"]
    for v in (a,):
        ax.axvline(v, color="0.5", lw=0.8, ls=":")
        ax.axhline(v, color="0.5", lw=0.8, ls=":")
    d1, d2, one = crit["diagonal_saddle"], crit["diagonal_maximum"], crit["one_coil"]
    if insets:
        _potential_insets(ax, params, a, i_max)
    ax.plot([d1, d2], [d1, d2], "o", color="gold", mec="k", ms=7, zorder=6)
    ax.plot([one, 0.0], [0.0, one], "s", color="gold", mec="k", ms=7, zorder=6)
    ax.set_xlim(-i_max, i_max)
    ax.set_ylim(-i_max, i_max)
    ax.set_aspect("equal")
    ax.set_xlabel(with_units("i1: current of coil 1 (positive repels)", "A"))
    ax.set_ylabel(with_units("i2: current of coil 2 (positive repels)", "A"))
    handles = [
        Patch(facecolor=_REGION_COLOURS[0], label="minimum (both omega$^2$ > 0)"),
        Patch(facecolor=_REGION_COLOURS[1], label="saddle (one omega$^2$ < 0)"),
        Patch(facecolor=_REGION_COLOURS[2], edgecolor="0.5", label="maximum (both < 0)"),
        Line2D([], [], color="tab:orange", lw=1.6, label="omega$_1^2$ = 0 (5)"),
        Line2D([], [], color="tab:red", lw=1.6, ls="--", label="omega$_2^2$ = 0 (5)"),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            color="gold",
            mec="k",
            label=f"on the diagonal: {d1:.4f} A, {d2:.4f} A",
        ),
        Line2D(
            [],
            [],
            ls="",
            marker="s",
            color="gold",
            mec="k",
            label=f"one coil (other at 0): {one:.4f} A",
        ),
        Line2D([], [], color="0.5", lw=0.8, ls=":", label=f"asymptotes: {a:.4f} A"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize="small", frameon=False)
    mags = f" ({magnets} magnets)" if magnets else ""
    ax.set_title(
        "type of the equilibrium phi1 = phi2 = 0 from the eigenfrequencies (5)"
        + mags
        + "\ninsets: level lines of the potential (4) over phi1, phi2 in [-1, 1] rad",
        fontsize="medium",
    )
    return fig


#: where the potential insets sit, in units of the asymptote current: clear of the boundaries
_INSET_AT = (-1.75, -0.7, 0.45, 1.75)


def _potential_insets(ax, params: K.ModelParams, a: float, i_max: float) -> None:
    phi = np.linspace(-1.0, 1.0, 61)
    F1, F2 = np.meshgrid(phi, phi)
    centres = [c * a for c in _INSET_AT if abs(c * a) < i_max]
    size = 0.42 * a
    for c1 in centres:
        for c2 in centres:
            V = np.asarray(K.quadratic_potential(F1, F2, params, c1, c2))
            sub = ax.inset_axes([c1 - size / 2, c2 - size / 2, size, size], transform=ax.transData)
            sub.contour(phi, phi, V, levels=9, colors="k", linewidths=0.5)
            sub.set_xticks([])
            sub.set_yticks([])
            sub.set_aspect("equal")
            sub.patch.set_alpha(0.6)


# -- comparison panels of `sweep reproduce` ----------------------------------------------------


#: Q = cos(Delta) is drawn only where both pendulums hold energy: near |P| = 1 one of them is
#: almost at rest and its phase (hence Q) is noise
Q_SHOWN_BELOW = 0.95


def _stopped(ds: xr.Dataset) -> xr.Dataset:
    """The part of a trajectory up to its stop time t_stop (energy floor, hold lost, status)."""
    if "t_stop" in ds and np.isfinite(float(ds["t_stop"])):
        return ds.sel(t=slice(None, float(ds["t_stop"])))
    return ds


def _q_shown(ds: xr.Dataset) -> np.ndarray:
    return np.where(np.abs(ds["P"].values) < Q_SHOWN_BELOW, ds["Q"].values, np.nan)


def series_figure(
    runs: Sequence[tuple[str, xr.Dataset, dict]],
    *,
    quantities: Sequence[str] = ("i1", "P", "Q"),
    title: str = "",
    level: float | None = -0.9,
    labels: dict[str, str] | None = None,
) -> Figure:
    """series_figure(runs, *, quantities, title, level=-0.9, labels=None) -> Figure: the
    chosen series of several trajectories against time, one panel per quantity, one line per
    run (label, dataset, line style keywords).

    Each run is drawn up to its stop time t_stop (when it has one); Q only where
    |P| < Q_SHOWN_BELOW; ``level`` marks P = -s_reach on the P panel; ``labels`` overrides
    the y labels."""
    ylabels = {
        "i1": with_units("i1, coil 1", "A"),
        "i2": with_units("i2, coil 2", "A"),
        "E": with_units("E", "rad2 s-2"),
        "P": "P, energy distribution",
        "Q": f"Q = cos(Delta)\n(where |P| < {Q_SHOWN_BELOW:g})",
    } | (labels or {})
    fig = Figure(figsize=(10.0, 2.4 * len(quantities) + 1.0), layout="constrained")
    axs = fig.subplots(len(quantities), 1, sharex=True, squeeze=False).ravel()
    for ax, q in zip(axs, quantities, strict=True):
        for label, ds, style in runs:
            if q not in ds:
                continue
            part = _stopped(ds)
            y = _q_shown(part) if q == "Q" and "P" in part else part[q].values
            ax.plot(part["t"].values, y, label=label, **({"lw": 1.0} | style))
        ax.set_ylabel(ylabels.get(q, q))
        if q in ("P", "Q"):
            ax.set_ylim(-1.05, 1.05)
        if q == "P" and level is not None:
            ax.axhline(level, color="0.5", ls=":", lw=1)
        ax.grid(alpha=0.3)
    handles, names = {}, []
    for ax in axs:
        for h, n in zip(*ax.get_legend_handles_labels(), strict=True):
            if n not in handles:
                handles[n] = h
                names.append(n)
    fig.legend(
        [handles[n] for n in names],
        names,
        loc="outside lower center",
        ncol=min(3, len(names)),
        fontsize="small",
        frameon=False,
    )
    axs[-1].set_xlabel(with_units("t", "s"))
    if title:
        fig.suptitle(
            title + "\neach run drawn up to its stop time (energy floor or hold lost)",
            fontsize="medium",
        )
    return fig


def fig13_figure(cases: Sequence[tuple[str, xr.Dataset, xr.Dataset]], *, title: str = "") -> Figure:
    """fig13_figure(cases, *, title) -> Figure: per start (label, full, averaged), P and Q
    against time up to each run's stop time (full model solid, averaged dashed; Q where
    |P| < Q_SHOWN_BELOW) and the configuration plane of the full model."""
    fig = Figure(figsize=(12.0, 2.9 * len(cases) + 0.8), layout="constrained")
    gs = fig.add_gridspec(len(cases), 2, width_ratios=(3.0, 1.0))
    first = None
    for k, (label, full, avg) in enumerate(cases):
        ax = fig.add_subplot(gs[k, 0], sharex=first)
        first = first or ax
        f, a = _stopped(full), _stopped(avg)
        ax.plot(
            f["t"].values, f["P"].values, color="tab:green", lw=1.0, label="P, full model (6)-(7)"
        )
        ax.plot(
            a["t"].values,
            a["P"].values,
            color="darkgreen",
            ls="--",
            lw=1.2,
            label="P, averaged model",
        )
        ax.plot(
            f["t"].values,
            _q_shown(f),
            color="tab:brown",
            lw=0.6,
            alpha=0.8,
            label=f"Q, full model (where |P| < {Q_SHOWN_BELOW:g})",
        )
        ax.plot(a["t"].values, _q_shown(a), color="k", ls="--", lw=0.9, label="Q, averaged model")
        ax.axhline(-0.9, color="0.5", ls=":", lw=1)
        ax.set_ylim(-1.05, 1.05)
        ax.set_ylabel(f"{label}\nP, Q")
        ax.grid(alpha=0.3)
        if k == 0:
            fig.legend(loc="outside lower center", fontsize="small", ncol=4, frameon=False)
        if k == len(cases) - 1:
            ax.set_xlabel(with_units("t", "s"))
        else:
            ax.tick_params(labelbottom=False)
        plane = fig.add_subplot(gs[k, 1])
        plane.plot(full["phi1"].values, full["phi2"].values, lw=0.3, color="tab:purple")
        lim = 1.05 * float(np.nanmax(np.abs([full["phi1"].values, full["phi2"].values])))
        plane.set_xlim(-lim, lim)
        plane.set_ylim(-lim, lim)
        plane.set_aspect("equal")
        plane.set_xlabel(with_units("phi1", "rad"), fontsize="small")
        plane.set_ylabel(with_units("phi2", "rad"), fontsize="small")
        plane.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig
