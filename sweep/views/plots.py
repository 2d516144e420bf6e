"""Basin-map figures (`sweep plot`): any maps of ``sweep.views.maps`` drawn with one shared
colour scale, a 0/1 map not averaged over anything with a yes/no legend (not a colour bar),
angle axes ticked in multiples of pi.

Labels, units, values and angle ticks come from ``sweep.views.labels``, the one place for them.
Figures are ``matplotlib.figure.Figure`` objects (no pyplot state), safe in any process.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import xarray as xr
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle

from .labels import axis_label, pi_axis, with_units, wrap_label
from .maps import BasinMap, is_angle_dim, is_boolean, is_code, is_fraction, map_title


def _colour_label(m: BasinMap, short: bool = False) -> str:
    """The colour bar's label: the variable, its long_name, its reduction and units,
    wrapped at 50 characters (``wrap_label``); ``short`` (a profile's y axis, one line):
    the variable and its reduction only (the long_name is the title's)."""
    units = m.data.attrs.get("units", "")
    long_name = m.data.attrs.get("long_name", m.var)
    what = m.var if short else f"{m.var}: {long_name}"
    if m.reduced and is_boolean(m.data.attrs):
        what = f"fraction of done points with {what}"
        what = f"{m.var}: fraction of done points" if short else what
    elif m.reduced and is_fraction(m.data.attrs):
        what = f"{m.var}: mean over done points" if short else f"mean over done points of {what}"
    elif m.only_success:
        what = f"{what}, mean of successful points"
    return "\n".join(wrap_label(with_units(what, units), 50))


def _norm_kw(maps: list[BasinMap]) -> dict:
    """One colour scale for every panel: [0, 1] for fractions and probabilities, the codes
    for flags, else
    the joint range of the panels' finite values."""
    attrs = maps[0].data.attrs
    if is_boolean(attrs) or is_fraction(attrs):
        return {"vmin": 0.0, "vmax": 1.0}
    if is_code(attrs):
        n = len(attrs["flag_values"])
        return {"vmin": -0.5, "vmax": n - 0.5}
    values = np.concatenate([np.ravel(m.data.values) for m in maps])
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {}
    lo, hi = float(finite.min()), float(finite.max())
    if lo == hi:
        lo, hi = lo - 0.5 * max(abs(lo), 1.0), hi + 0.5 * max(abs(hi), 1.0)
    return {"vmin": lo, "vmax": hi}


def _is_log(values: np.ndarray) -> bool:
    """Log-spaced positive values, or positive values spanning two decades or more (such as
    update periods 0.001, 0.002, 0.005, ... 1 s): a log axis."""
    v = np.sort(np.asarray(values, np.float64))
    if v.size < 3 or v[0] <= 0:
        return False
    if v[-1] / v[0] >= 100.0:
        return True
    dl = np.diff(np.log(v))
    return bool(np.allclose(dl, dl[0], rtol=1e-6) and not np.allclose(np.diff(v), v[1] - v[0]))


def _format_axis(ds: xr.Dataset, ax, dim: str, which: str, values: np.ndarray) -> None:
    axis = ax.xaxis if which == "x" else ax.yaxis
    (ax.set_xlabel if which == "x" else ax.set_ylabel)(axis_label(ds, dim, 45))
    if _is_log(values):
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    elif is_angle_dim(ds, dim):
        pi_axis(axis, float(np.min(values)), float(np.max(values)))


def _cell_edges(values: np.ndarray) -> np.ndarray:
    """The n + 1 cell edges of n coordinate values: midpoints (as shading="nearest" takes
    them), geometric midpoints where the axis is logarithmic (``_is_log``), so that every
    cell, the first included, is drawn around its value (a linear first edge below 0 would
    cut it off a log axis)."""
    v = np.asarray(values, np.float64)
    if v.size < 2:
        return np.array([v[0] - 0.5, v[0] + 0.5]) if v.size else v
    u = np.log(v) if _is_log(v) else v
    mid = 0.5 * (u[1:] + u[:-1])
    edges = np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
    return np.exp(edges) if _is_log(v) else edges


def _binary(m: BasinMap) -> bool:
    """A 0/1 map drawn as yes/no: a flag of values 0 and 1 not averaged over anything."""
    return is_boolean(m.data.attrs) and not m.reduced


#: the colours of a 0/1 map: no, yes (viridis' ends)
_NO, _YES = "#440154", "#fde725"


def _draw_map(ds, ax, m: BasinMap, kw: dict, *, empty: str):
    """One panel: pcolormesh (or a line for 1-D maps); returns the mesh (None for 1-D) and
    the legend handles of the masked cells."""
    xv = np.asarray(m.data[m.x].values)
    handles: list = []
    if m.y is None:  # a profile: one legend entry per series, its band drawn in its colour
        binary = _binary(m)
        (line,) = ax.plot(xv, m.data.values, "o" if binary else "o-")
        handle: object = line
        if m.band is not None:
            lo, hi = (np.asarray(b.values, np.float64) for b in m.band)
            band = ax.fill_between(xv, lo, hi, alpha=0.25, lw=0, color=line.get_color())
            handle = (band, line)
        handles.append((handle, m.label or m.var))
        if "vmin" in kw:
            lo, hi = (0.0, 1.0) if binary else (kw["vmin"], kw["vmax"])
            pad = 0.05 * (hi - lo)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(_colour_label(m, short=True))
        if binary:
            ax.set_yticks([0, 1], labels=["no", "yes"])
        _format_axis(ds, ax, m.x, "x", xv)
        ax.grid(alpha=0.3)
        return None, handles
    yv = np.asarray(m.data[m.y].values)
    xe, ye = _cell_edges(xv), _cell_edges(yv)  # on a log axis, edges in log space
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(m.data.values), shading="flat", **kw)
    ax.set_facecolor("0.8")  # done, but no value (NaN)
    if np.isnan(m.data.values[m.any_done.values]).any():
        handles.append(Patch(facecolor="0.8", label=empty))
    not_done = ~m.any_done.values
    if not_done.any():
        white = ListedColormap(["white"])
        ax.pcolormesh(xe, ye, np.ma.masked_where(~not_done, not_done), cmap=white, shading="flat")
        handles.append(Patch(facecolor="white", edgecolor="0.5", label="not done"))
    if m.uncertified is not None and m.uncertified.values.any():
        _hatch(ax, xe, ye, m.uncertified.values)
        handles.append(
            Patch(facecolor="none", edgecolor="0.15", hatch="////", label="not certified")
        )
    _format_axis(ds, ax, m.x, "x", xv)
    _format_axis(ds, ax, m.y, "y", yv)
    return mesh, handles


def _hatch(ax, xe, ye, cells: np.ndarray) -> None:
    """Hatch the cells (bool, shape (len(ye) - 1, len(xe) - 1)) over the map."""
    for j, i in zip(*np.nonzero(cells), strict=True):
        ax.add_patch(
            Rectangle(
                (xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], fill=False, hatch="////",
                edgecolor="0.15", lw=0,
            )
        )  # fmt: skip


def _grid_shape(n: int) -> tuple[int, int]:
    cols = min(n, 3) if n != 4 else 2
    return math.ceil(n / cols), cols


def maps_figure(
    ds: xr.Dataset,
    maps: list[BasinMap],
    *,
    difference: bool = False,
    title: str | None = None,
) -> Figure:
    """maps_figure(ds, maps, *, difference=False, title=None) -> Figure: one panel per map,
    all on one colour scale with one colour bar; ``difference`` adds a panel of
    maps[1] - maps[0] (what control adds over the free system) on its own diverging scale.

    Panels are titled by the map's ``label`` (a facet value, "free system") and the figure
    by what every panel shares (``map_title``): the variable, its reduction, the fixed values
    (nearest matches stated), the model, law and magnets; ``title`` (--title) is a heading
    above it. Maps of a 0/1 variable not averaged over anything get a yes/no legend instead
    of a colour bar.
    """
    if not maps:
        raise ValueError("maps_figure needs at least one map")
    m0 = maps[0]
    one_d = m0.y is None
    n_panels = 1 if one_d and len(maps) > 1 else len(maps) + int(difference)
    rows, cols = _grid_shape(n_panels)
    fig = Figure(figsize=(1.2 + 4.6 * cols, 0.9 + 3.9 * rows), layout="constrained")
    axs = np.atleast_1d(fig.subplots(rows, cols, squeeze=False).ravel())
    for ax in axs[n_panels:]:
        ax.remove()
    kw = _norm_kw(maps)
    code = is_code(m0.data.attrs)
    if code:
        kw["cmap"] = "viridis"
    binary = all(_binary(m) for m in maps)
    if binary:  # yes/no, a legend instead of a 0-1 colour bar
        kw = {"vmin": -0.5, "vmax": 1.5, "cmap": ListedColormap([_NO, _YES])}
    empty = "no successful point" if m0.only_success else "no value (NaN)"
    meshes, handles = [], {}
    if one_d:  # profiles overlaid in one panel: one legend entry per series
        ax = axs[0]
        series = [h for m in maps for h in _draw_map(ds, ax, m, kw, empty=empty)[1]]
        band = any(m.band is not None for m in maps)
        if len(maps) > 1 or band:
            pooled = " of the pooled samples" if m0.reduced else ""
            ax.legend(
                [h for h, _ in series],
                [label for _, label in series],
                title=f"shaded: 95 % Wilson interval{pooled}" if band else None,
                title_fontsize="small",
                fontsize="small",
                frameon=False,
            )
        if m0.label and len(maps) == 1:
            ax.set_title(m0.label, fontsize="medium")
    else:
        for ax, m in zip(axs, maps, strict=False):
            mesh, h = _draw_map(ds, ax, m, kw, empty=empty)
            meshes.append(mesh)
            handles.update({p.get_label(): p for p in h})
            if m.label:
                ax.set_title(m.label, fontsize="medium")
        if binary and meshes[0] is not None:
            yes_no = {
                f"{m0.var}: yes": Patch(facecolor=_YES, edgecolor="0.5", label=f"{m0.var}: yes"),
                f"{m0.var}: no": Patch(facecolor=_NO, edgecolor="0.5", label=f"{m0.var}: no"),
            }
            handles = yes_no | handles
        elif meshes[0] is not None:
            cb = fig.colorbar(meshes[0], ax=list(axs[: len(maps)]), shrink=0.9)
            cb.set_label(_colour_label(m0))
            if code and "flag_meanings" in m0.data.attrs:
                meanings = m0.data.attrs["flag_meanings"].split()
                cb.set_ticks(range(len(meanings)), labels=meanings)
    if difference and not one_d:
        ax = axs[len(maps)]
        diff = maps[1].data - maps[0].data
        lim = 1.0 if is_boolean(m0.data.attrs) else float(np.nanmax(np.abs(diff.values)) or 1.0)
        d = replace(maps[1], data=diff.assign_attrs(m0.data.attrs), label="")
        mesh, _ = _draw_map(ds, ax, d, {"vmin": -lim, "vmax": lim, "cmap": "RdBu"}, empty=empty)
        ax.set_title("control adds: controlled - free", fontsize="medium")
        cb = fig.colorbar(mesh, ax=ax, shrink=0.9)
        cb.set_label(f"difference of {m0.var} " + ("fractions" if lim == 1.0 else "values"))
    if handles:
        fig.legend(
            handles=list(handles.values()),
            loc="outside lower left",
            ncol=len(handles),
            fontsize="small",
            frameon=False,
        )
    text = map_title(ds, m0, maps)
    if title:  # a heading (--title) above what the map shows, which is always said
        text = f"{title}\n{text}"
    fig.suptitle(text, fontsize="medium")
    return fig


def compare_figure(
    ds: xr.Dataset, free: BasinMap, controlled: BasinMap, title: str | None = None
) -> Figure:
    """compare_figure(ds, free, controlled) -> Figure: the free system beside the controlled
    one on one colour scale and, for 0/1 variables (success, held), a third panel of what
    control adds (controlled - free fraction). Other variables get no difference panel: a
    difference of mean times over different sets of successful points is no effect of
    control."""
    two_d = free.y is not None
    diff = two_d and is_boolean(free.data.attrs)
    return maps_figure(ds, [free, controlled], difference=diff, title=title)


def basin_map_figure(ds: xr.Dataset, m: BasinMap, title: str | None = None) -> Figure:
    """basin_map_figure(ds, m, title=None) -> matplotlib Figure: pcolormesh of one BasinMap (a
    line for 1-D maps), axes labeled from the coordinates' long_name and typeset units (angles
    in multiples of pi), a colour bar from the variable's (flag meanings as ticks for status
    codes; a yes/no legend for a 0/1 map not averaged); ``title`` is a heading above the
    map's own title (``map_title``)."""
    return maps_figure(ds, [m], title=title)
