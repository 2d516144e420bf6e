"""Figures: basin maps from a sweep store (`sweep plot`) and trajectory time histories.

``basin_map(ds, x=, y=, sel=, var=)`` picks the --sel values (nearest), masks points not done,
reduces every other dimension of size > 1 by the mean over its done points, and returns the 2-D
(or 1-D) field with a description of the reduction. ``basin_map_figure`` draws it;
``time_history_figure(ds)`` draws the output of ``sweep.simulate.simulate``. Figures are made
with ``matplotlib.figure.Figure`` (no pyplot state), so they are safe in any process.

A map never misleads about what it shows: an axis needs several values (a one-value axis is
refused); the title names every dimension averaged over (with its number of values) and every
fixed value with its units (selected, or the store's only value; the nearest value taken by
--sel, and what was asked), the model, law and magnets; ``map_notes`` gives the same as console
lines (a warning when control gains are averaged over: that mixes different controllers);
a 0/1 map (success, held) not averaged over anything gets a yes/no legend, not a colour bar;
angle axes are ticked in multiples of pi. Labels, units and values are written by
``sweep.labels``, the one place for them.
"""

from __future__ import annotations

import math
import os
import textwrap
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from .config import ConfigError
from .labels import axis_label, is_angle, number_text, pi_axis, point_texts, units_tex, value_text


def _is_boolean(attrs) -> bool:
    """A 0/1 flag variable (success, held): reduced by the mean (a fraction)."""
    return [int(v) for v in attrs.get("flag_values", [])] == [0, 1]


def _is_code(attrs) -> bool:
    """A flag variable of several codes (status): reduced by its largest value (the worst)."""
    return "flag_values" in attrs and not _is_boolean(attrs)


# -- basin maps ------------------------------------------------------------------------------


@dataclass
class BasinMap:
    """A field ready to draw: ``data`` has dims (y, x) or (x,) when y is None; NaN where no
    value (never reached, or not done: ``any_done`` is False)."""

    data: xr.DataArray
    any_done: xr.DataArray  # same dims: at least one point of the cell was computed
    x: str
    y: str | None
    var: str
    reduced: tuple[str, ...]
    selected: dict[str, float]
    n_missing: int
    #: the --sel values asked for (``selected`` holds the nearest values taken)
    asked: dict[str, float] = field(default_factory=dict)
    #: every dimension held at one value: selected, or the store's only value
    fixed: dict[str, float] = field(default_factory=dict)
    #: the number of values of each dimension in ``reduced``
    reduced_sizes: dict[str, int] = field(default_factory=dict)


def open_store(store: str | os.PathLike) -> xr.Dataset:
    """open_store(path) -> xarray.Dataset of a sweep store (``xr.open_zarr``, lazy).

    Raises
    ------
    ConfigError
        The path is missing or not a zarr store.
    """
    path = Path(store)
    if not path.exists():
        raise ConfigError(f"store {str(path)!r} does not exist; give the path of a sweep store")
    try:
        with warnings.catch_warnings():  # a store without consolidated metadata still opens
            warnings.filterwarnings("ignore", message="Failed to open Zarr store with consolidated")
            return xr.open_zarr(path)
    except Exception as err:
        raise ConfigError(
            f"store {str(path)!r} is not a zarr sweep store ({type(err).__name__})"
        ) from None


def _dims_text(ds: xr.Dataset) -> str:
    return ", ".join(f"{d} ({ds.sizes[d]})" for d in ds.dims)


def parse_sel(items: list[str], ds: xr.Dataset) -> dict[str, float]:
    """parse_sel(items, ds) -> {dim: value} of ["DIM=VALUE", ...] (values within each
    dimension's range; the nearest coordinate is taken later).

    Raises
    ------
    ConfigError
        Naming --sel: bad syntax, an unknown dimension, a value out of range or not a
        number, a dimension given twice.
    """
    out: dict[str, float] = {}
    for item in items:
        dim, eq, raw = item.partition("=")
        dim = dim.strip()
        if not eq or not dim:
            raise ConfigError(f"--sel {item!r}: expected DIM=VALUE, e.g. --sel i0=0.35")
        if dim not in ds.dims:
            raise ConfigError(
                f"--sel {item!r}: unknown dimension {dim!r}; allowed: {_dims_text(ds)}"
            )
        try:
            value = float(raw)
        except ValueError:
            raise ConfigError(f"--sel {item!r}: value {raw.strip()!r} is not a number") from None
        coord = np.asarray(ds[dim].values, np.float64)
        lo, hi = coord.min(), coord.max()
        tol = 0.5 * float(np.min(np.diff(np.sort(coord)))) if coord.size > 1 else 0.0
        tol = max(tol, 1e-9 * max(1.0, abs(lo), abs(hi)))
        if not (math.isfinite(value) and lo - tol <= value <= hi + tol):
            raise ConfigError(
                f"--sel {item!r}: {dim} = {value:g} is outside the store's range "
                f"[{lo:g}, {hi:g}]; allowed: a value within it (nearest is taken)"
            )
        if dim in out:
            raise ConfigError(f"--sel {item!r}: {dim} is selected twice; give it once")
        out[dim] = value
    return out


def basin_map(
    ds: xr.Dataset,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: list[str] | None = None,
    var: str = "success",
) -> BasinMap:
    """basin_map(ds, *, x, y, sel, var) -> BasinMap: the field of ``var`` over (x, y).

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep store (``open_store``).
    x, y : str, optional
        Dimensions. Defaults: x = E0 (or the first dimension with more than one value if E0
        has one), y = the first other dimension with more than one value (None gives a 1-D
        profile).
    sel : list of str, optional
        "DIM=VALUE" picks (nearest value).
    var : str
        A data variable other than ``done``.

    Returns
    -------
    BasinMap
        Points with done == 0 are masked; other dimensions of size > 1 are reduced by the mean
        over done points (0/1 flags: a fraction; flag codes such as ``status``: the largest
        value).

    Raises
    ------
    ConfigError
        A bad argument, named (--x, --y, --sel, --var), an axis with one value, or a store
        with no dimension of several values left to draw.
    """
    picks = parse_sel(sel or [], ds)
    if var not in ds.data_vars or var == "done":
        allowed = ", ".join(v for v in ds.data_vars if v != "done")
        raise ConfigError(f"--var {var!r}: not a variable of the store; allowed: {allowed}")
    for flag, dim in (("--x", x), ("--y", y)):
        if dim is not None and dim not in ds.dims:
            raise ConfigError(f"{flag} {dim!r}: unknown dimension; allowed: {_dims_text(ds)}")
        if dim is not None and dim in picks:
            raise ConfigError(f"{flag} {dim!r}: {dim} is also given to --sel; drop one of them")
    if x is not None and x == y:
        raise ConfigError(f"--y {y!r}: the same dimension as --x; pick another")
    free = [d for d in ds.dims if d not in picks and ds.sizes[d] > 1]
    for flag, dim in (("--x", x), ("--y", y)):
        if dim is not None and ds.sizes[dim] < 2:
            several = ", ".join(f"{d} ({ds.sizes[d]})" for d in free) or "none"
            raise ConfigError(
                f"{flag} {dim!r}: {dim} has one value in this store "
                f"({number_text(float(ds[dim].values[0]))}), an axis needs several; "
                f"allowed: {several}"
            )
    if not free:
        raise ConfigError(
            f"nothing to map: every dimension of the store has one value or is selected "
            f"({_dims_text(ds)}); drop a --sel"
        )
    if x is None:
        x = "E0" if "E0" in free else free[0]
        if x == y:
            x = next((d for d in free if d != y), x)
    if y is None:
        y = next((d for d in free if d != x), None)

    da = ds[var]
    done = ds["done"] if "done" in ds.data_vars else xr.ones_like(da, dtype=np.uint8)
    if picks:
        da = da.sel(picks, method="nearest")
        done = done.sel(picks, method="nearest")
    selected = {d: float(da[d].values) for d in picks}
    da = da.astype(np.float64).where(done == 1)
    reduced = tuple(d for d in da.dims if d not in (x, y) and da.sizes[d] > 1)
    keep = (y, x) if y is not None else (x,)

    def to_map(a: xr.DataArray, how: str) -> xr.DataArray:
        if reduced:
            a = getattr(a, how)(reduced, skipna=True)
        a = a.squeeze([d for d in a.dims if d not in keep], drop=True)
        return a.transpose(*keep).compute()

    data = to_map(da, "max" if _is_code(ds[var].attrs) else "mean")
    data.attrs = dict(ds[var].attrs)
    any_done = to_map(done, "max") == 1
    n_missing = int((done == 0).sum().compute())
    single = {d: float(np.ravel(ds[d].values)[0]) for d in ds.dims if ds.sizes[d] == 1}
    fixed = {d: selected.get(d, single.get(d)) for d in ds.dims if d in selected or d in single}
    sizes = {d: int(ds.sizes[d]) for d in reduced}
    return BasinMap(data, any_done, x, y, var, reduced, selected, n_missing, picks, fixed, sizes)


def _gain_dims() -> set[str]:
    """The dimensions that are control gains (a mean over them mixes different controllers)."""
    import kernels as K

    return set(K.gain_specs())


def _what(m: BasinMap) -> str:
    if not m.reduced:
        return m.var
    if _is_boolean(m.data.attrs):
        return f"{m.var} fraction"
    return f"worst {m.var}" if _is_code(m.data.attrs) else f"mean {m.var}"


def _reduced_text(m: BasinMap) -> str:
    return ", ".join(f"{d} ({m.reduced_sizes.get(d, '?')} values)" for d in m.reduced)


def _fixed_text(ds: xr.Dataset, m: BasinMap, tex: bool = True) -> str:
    parts = []
    for d, v in m.fixed.items():
        text = f"{d} = {value_text(v, ds[d].attrs.get('units'), tex)}"
        asked = m.asked.get(d)
        if asked is not None and not math.isclose(asked, v, rel_tol=1e-9, abs_tol=1e-12):
            text += f" (nearest to {number_text(asked, 6)})"
        parts.append(text)
    return ", ".join(parts)


def map_title(ds: xr.Dataset, m: BasinMap) -> str:
    """map_title(ds, m) -> the title of a basin map: what it shows and what it averages over
    (each dimension with its number of values), the fixed values with their units (the value
    --sel took, and the value asked where the nearest was taken), the model, law and magnets,
    and the points not done yet."""
    lines = [_what(m) + (f" over {_reduced_text(m)}" if m.reduced else "")]
    fixed = _fixed_text(ds, m)
    if fixed:
        lines.append(f"at {fixed}")
    a = ds.attrs
    run = [
        f"{a['model']} model" if a.get("model") else "",
        f"law {a['control_law']}" if a.get("control_law") else "",
        f"{a['magnets']} magnets" if a.get("magnets") else "",
    ]
    if any(run):
        lines.append(", ".join(r for r in run if r))
    if m.n_missing:
        lines.append(f"({m.n_missing} points not done yet)")
    return "\n".join(lines)


def map_notes(ds: xr.Dataset, m: BasinMap) -> list[str]:
    """map_notes(ds, m) -> console lines of what the map does not show: a "note:" for each
    --sel that took a nearest value, a "warning:" when it averages over dimensions (gains
    named: a mean over gains mixes different controllers)."""
    out = []
    for d, asked in m.asked.items():
        took = m.selected[d]
        if not math.isclose(asked, took, rel_tol=1e-9, abs_tol=1e-12):
            values = np.asarray(ds[d].values, np.float64)
            shown = ", ".join(number_text(v) for v in values[:8]) + (
                ", ..." if values.size > 8 else ""
            )
            out.append(
                f"note: --sel {d}={number_text(asked, 6)} took {d} = "
                f"{value_text(took, ds[d].attrs.get('units'), tex=False)}, the nearest of "
                f"{shown}"
            )
    if m.reduced:
        gains = [d for d in m.reduced if d in _gain_dims()]
        how = "the largest value (worst code)" if _is_code(m.data.attrs) else "the mean"
        msg = (
            f"warning: {m.var} is reduced to {how} over {_reduced_text(m)}, which are not "
            "on the axes"
        )
        if gains:
            are = "is a control gain" if len(gains) == 1 else "are control gains"
            msg += f"; {', '.join(gains)} {are}: the map mixes different controllers"
        msg += f"; pick values with --sel {m.reduced[0]}=VALUE or put them on --x/--y"
        out.append(msg)
    return out


def _is_log(values: np.ndarray) -> bool:
    v = np.sort(np.asarray(values, np.float64))
    if v.size < 3 or v[0] <= 0:
        return False
    dl = np.diff(np.log(v))
    return bool(np.allclose(dl, dl[0], rtol=1e-6) and not np.allclose(np.diff(v), v[1] - v[0]))


def _binary(m: BasinMap) -> bool:
    """A 0/1 map drawn as yes/no: a flag of values 0 and 1 not averaged over anything."""
    return _is_boolean(m.data.attrs) and not m.reduced


def _format_axis(ds: xr.Dataset, ax, dim: str, which: str, values: np.ndarray) -> None:
    axis = ax.xaxis if which == "x" else ax.yaxis
    (ax.set_xlabel if which == "x" else ax.set_ylabel)(axis_label(ds, dim))
    if _is_log(values):
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    elif is_angle(ds[dim].attrs.get("units", "")):
        pi_axis(axis, float(np.min(values)), float(np.max(values)))


#: colours of the yes/no legend of a binary map: viridis' ends, as the fraction scale uses
_NO, _YES = "#440154", "#fde725"


def basin_map_figure(ds: xr.Dataset, m: BasinMap, title: str | None = None) -> Figure:
    """basin_map_figure(ds, m, title=None) -> matplotlib Figure: pcolormesh of a BasinMap (a
    line for 1-D maps), axes labeled from the coordinates' long_name and typeset units (angles
    in multiples of pi), the title of ``map_title`` (``title``, e.g. --title, goes above it);
    a 0/1 map not averaged gets a yes/no legend, a fraction the 0-1 colour bar, status codes
    their flag meanings."""
    fig = Figure(figsize=(7.0, 5.6), layout="constrained")
    ax = fig.add_subplot()
    units = m.data.attrs.get("units", "")
    long_name = m.data.attrs.get("long_name", m.var)
    what = f"{m.var}: {long_name}"
    bounded, code, binary = _is_boolean(m.data.attrs), _is_code(m.data.attrs), _binary(m)
    if m.reduced and bounded:
        what = f"fraction of done points with {what}"
    cb_label = "\n".join(textwrap.wrap(what, 50))
    u = units_tex(units)
    if u:
        cb_label += f" [{u}]"
    xv = np.asarray(m.data[m.x].values)
    if m.y is None:
        ax.plot(xv, m.data.values, "o-" if not binary else "o", color="tab:blue")
        ax.set_ylabel(cb_label)
        if bounded:
            ax.set_ylim(-0.05, 1.05)
        if binary:
            ax.set_yticks([0, 1], labels=["no", "yes"])
        ax.grid(alpha=0.3)
    else:
        yv = np.asarray(m.data[m.y].values)
        kw: dict = {"vmin": 0.0, "vmax": 1.0} if bounded else {}
        if code:
            n_codes = len(m.data.attrs["flag_values"])
            kw = {"vmin": -0.5, "vmax": n_codes - 0.5, "cmap": "viridis"}
        if binary:
            kw = {"vmin": -0.5, "vmax": 1.5, "cmap": ListedColormap([_NO, _YES])}
        mesh = ax.pcolormesh(xv, yv, np.ma.masked_invalid(m.data.values), shading="nearest", **kw)
        ax.set_facecolor("0.8")  # done, but no value (NaN)
        legend = []
        if binary:
            legend += [
                Patch(facecolor=_YES, edgecolor="0.5", label=f"{m.var}: yes"),
                Patch(facecolor=_NO, edgecolor="0.5", label=f"{m.var}: no"),
            ]
        if np.isnan(m.data.values[m.any_done.values]).any():
            legend.append(Patch(facecolor="0.8", label="no value (NaN)"))
        not_done = ~m.any_done.values
        if not_done.any():
            white = ListedColormap(["white"])
            ax.pcolormesh(
                xv, yv, np.ma.masked_where(~not_done, not_done), cmap=white, shading="nearest"
            )
            legend.append(Patch(facecolor="white", edgecolor="0.5", label="not done"))
        if not binary:
            cb = fig.colorbar(mesh, ax=ax)
            cb.set_label(cb_label)
            if code and "flag_meanings" in m.data.attrs:
                meanings = m.data.attrs["flag_meanings"].split()
                cb.set_ticks(range(len(meanings)), labels=meanings)
        if legend:
            ax.legend(
                handles=legend,
                loc="upper left",
                bbox_to_anchor=(1.02, 1.0),
                fontsize="small",
                frameon=False,
                title="\n".join(textwrap.wrap(long_name, 28)) if binary else None,
                title_fontsize="small",
            )
        _format_axis(ds, ax, m.y, "y", yv)
    _format_axis(ds, ax, m.x, "x", xv)
    ax.set_title(map_title(ds, m), fontsize="medium")
    if title:
        fig.suptitle(title)
    return fig


# -- time histories --------------------------------------------------------------------------


def _legend(ax) -> None:
    """A legend to the right of the panel, clear of the curves."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)


def time_history_figure(ds: xr.Dataset) -> Figure:
    """time_history_figure(ds) -> Figure: currents, angles, E, and P with Q, against time.

    Parameters
    ----------
    ds : xarray.Dataset
        A trajectory dataset of ``sweep.simulate.simulate``.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per quantity (angles only where the dataset has them); the time of
        localization t_reach (if any), the stop time and the s_reach level of the target are
        marked.
    """
    has_angles = all(k in ds for k in ("phi1", "phi2"))
    n = 4 if has_angles else 3
    fig = Figure(figsize=(10.0, 2.1 * n + 0.6), layout="constrained")
    axs = fig.subplots(n, 1, sharex=True)
    t = ds["t"].values
    ax = axs[0]
    ax.plot(t, ds["i1"].values, label="i1 (coil 1)")
    ax.plot(t, ds["i2"].values, label="i2 (coil 2)", ls="--")
    ax.set_ylabel("current [A]")
    _legend(ax)
    k = 1
    if has_angles:
        ax = axs[k]
        ax.plot(t, ds["phi1"].values, lw=0.6, label="phi1")
        ax.plot(t, ds["phi2"].values, lw=0.6, label="phi2", alpha=0.8)
        ax.set_ylabel("angle [rad]")
        _legend(ax)
        k += 1
    ax = axs[k]
    ax.plot(t, ds["E"].values, color="k")
    ax.set_ylabel("E [rad$^2$ s$^{-2}$]")
    ax.set_ylim(bottom=0)
    ax = axs[k + 1]
    ax.plot(t, ds["P"].values, label="P (energy\ndistribution)")
    ax.plot(t, ds["Q"].values, label="Q = cos(Delta)", lw=0.8, alpha=0.8)
    s_reach = float(ds.attrs.get("s_reach", 0.9))
    target = int(ds.attrs.get("target", 2))
    level = -s_reach if target == 2 else s_reach
    ax.axhline(level, color="0.5", ls=":", lw=1, label=f"P = {level:g}\n(s_reach level)")
    ax.set_ylim(-1.05, 1.05)
    ax.set_ylabel("P, Q")
    ax.set_xlabel("t [s]")
    _legend(ax)
    t_reach = float(ds["t_reach"]) if "t_reach" in ds else math.nan
    t_stop = float(ds["t_stop"]) if "t_stop" in ds else math.nan
    for a in axs:
        if math.isfinite(t_reach):
            a.axvline(t_reach, color="tab:red", lw=0.8, ls="--")
        if math.isfinite(t_stop) and t_stop < t[-1]:
            a.axvline(t_stop, color="0.4", lw=0.8, ls="-.")
        a.grid(alpha=0.3)
    axs[0].set_xlim(t[0], t[-1])
    success = bool(ds.get("success", False))
    verdict = "success" if success else "no success"
    mark = f"t_reach = {t_reach:.3g} s (red)" if math.isfinite(t_reach) else "not reached"
    if math.isfinite(t_stop) and t_stop < t[-1]:
        status = int(ds.get("status", 0))
        if status:
            why = ds["status"].attrs.get("flag_meanings", "").split()[status].replace("_", " ")
        elif math.isfinite(t_reach) and not success:
            why = "hold lost"
        else:
            why = "energy floor"
        mark += f", stopped at t_stop = {t_stop:.3g} s (grey): {why}"
    head = str(ds.attrs.get("title", "trajectory")).split("; ", 1)[0]
    state, gains = point_texts(ds.attrs)
    point = f"\n{state}; {gains}" if state else ""
    fig.suptitle(f"{head}{point}\n{verdict}: {mark}", fontsize="medium")
    return fig
