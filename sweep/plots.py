"""Figures: basin maps from a sweep store (`sweep plot`) and trajectory time histories.

``basin_map(ds, x=, y=, sel=, var=)`` picks the --sel values (nearest), masks points not done,
reduces every other dimension of size > 1 by the mean over its done points, and returns the 2-D
(or 1-D) field with a description of the reduction. ``basin_map_figure`` draws it;
``time_history_figure(ds)`` draws the output of ``sweep.simulate.simulate``. Figures are made
with ``matplotlib.figure.Figure`` (no pyplot state), so they are safe in any process.
"""

from __future__ import annotations

import math
import os
import textwrap
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from .config import ConfigError
from .labels import point_texts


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
        A bad argument, named (--x, --y, --sel, --var).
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
    if x is None:
        x = "E0" if "E0" in free or not free else free[0]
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
    return BasinMap(data, any_done, x, y, var, reduced, selected, n_missing)


def _axis_label(ds: xr.Dataset, dim: str) -> str:
    attrs = ds[dim].attrs
    name = attrs.get("long_name", dim)
    units = attrs.get("units", "")
    label = f"{dim}: {name}" if name != dim else dim
    if units and units != "1":
        label += f" [{units}]"
    return "\n".join(textwrap.wrap(label, 60))


def _is_log(values: np.ndarray) -> bool:
    v = np.sort(np.asarray(values, np.float64))
    if v.size < 3 or v[0] <= 0:
        return False
    dl = np.diff(np.log(v))
    return bool(np.allclose(dl, dl[0], rtol=1e-6) and not np.allclose(np.diff(v), v[1] - v[0]))


def _title(m: BasinMap) -> str:
    if m.reduced:
        what = (
            f"{m.var} fraction"
            if _is_boolean(m.data.attrs)
            else (f"worst {m.var}" if _is_code(m.data.attrs) else f"mean {m.var}")
        )
        title = f"{what} over {', '.join(m.reduced)}"
    else:
        title = m.var
    if m.selected:
        title += " at " + ", ".join(f"{d} = {v:.4g}" for d, v in m.selected.items())
    if m.n_missing:
        title += f"\n({m.n_missing} points not done yet)"
    return title


def basin_map_figure(ds: xr.Dataset, m: BasinMap) -> Figure:
    """basin_map_figure(ds, m) -> matplotlib Figure: pcolormesh of a BasinMap (a line for
    1-D maps), axes labeled from the coordinates' long_name and units, a colour bar from the
    variable's (flag meanings as ticks for status codes)."""
    fig = Figure(figsize=(7.0, 5.2), layout="constrained")
    ax = fig.add_subplot()
    units = m.data.attrs.get("units", "")
    long_name = m.data.attrs.get("long_name", m.var)
    what = f"{m.var}: {long_name}"
    bounded, code = _is_boolean(m.data.attrs), _is_code(m.data.attrs)
    if m.reduced and bounded:
        what = f"fraction of done points with {what}"
    cb_label = "\n".join(textwrap.wrap(what, 50))
    if units and units != "1":
        cb_label += f" [{units}]"
    xv = np.asarray(m.data[m.x].values)
    if m.y is None:
        ax.plot(xv, m.data.values, "o-")
        ax.set_ylabel(cb_label)
        if bounded:
            ax.set_ylim(-0.05, 1.05)
    else:
        yv = np.asarray(m.data[m.y].values)
        kw = {"vmin": 0.0, "vmax": 1.0} if bounded else {}
        if code:
            n_codes = len(m.data.attrs["flag_values"])
            kw = {"vmin": -0.5, "vmax": n_codes - 0.5, "cmap": "viridis"}
        mesh = ax.pcolormesh(xv, yv, np.ma.masked_invalid(m.data.values), shading="nearest", **kw)
        ax.set_facecolor("0.8")  # done, but no value (NaN)
        legend = [Patch(facecolor="0.8", label="no value (NaN)")]
        not_done = ~m.any_done.values
        if not_done.any():
            white = ListedColormap(["white"])
            ax.pcolormesh(
                xv, yv, np.ma.masked_where(~not_done, not_done), cmap=white, shading="nearest"
            )
            legend.append(Patch(facecolor="white", edgecolor="0.5", label="not done"))
        cb = fig.colorbar(mesh, ax=ax)
        cb.set_label(cb_label)
        if code and "flag_meanings" in m.data.attrs:
            meanings = m.data.attrs["flag_meanings"].split()
            cb.set_ticks(range(len(meanings)), labels=meanings)
        ax.set_ylabel(_axis_label(ds, m.y))
        if np.isnan(m.data.values).any():
            ax.legend(
                handles=legend,
                loc="upper left",
                bbox_to_anchor=(0.0, -0.16),
                ncol=2,
                fontsize="small",
                frameon=False,
            )
        if _is_log(yv):
            ax.set_yscale("log")
    ax.set_xlabel(_axis_label(ds, m.x))
    if _is_log(xv):
        ax.set_xscale("log")
    ax.set_title(_title(m))
    law = ds.attrs.get("control_law")
    model = ds.attrs.get("model")
    if law or model:
        fig.suptitle(f"{model} model, law {law}", fontsize="small")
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
