"""Figures from a sweep store (`sweep plot`) and from trajectories (`sweep simulate --png`).

Basin maps: ``basin_map(ds, x=, y=, sel=, var=)`` picks the --sel values (nearest), masks
points not done, reduces every other dimension of size > 1 by the mean over its done points
and returns the 2-D (or 1-D) field with a description of the reduction; ``t_reach`` and
``E_reach`` are shaded inside the success region (successful points only). ``facet_maps``
gives one map per value of a dimension, ``compare_maps`` the free system (i0 = 0) beside the
controlled one, ``maps_figure`` draws any of them with one shared colour scale, and
``cost_table``/``cost_figure`` give success against coil Joule energy per gain setting.
``time_history_figure(ds, compare=None)`` draws a ``sweep.simulate.simulate`` output.

A map never misleads about what it shows: an axis needs several values (a one-value axis is
refused); the title names every dimension averaged over (with its number of values) and every
fixed value with its units (selected, or the store's only value; the nearest value taken by
--sel, and what was asked), the model, law and magnets; ``map_notes`` gives the same as console
lines (a warning when control gains are averaged over: that mixes different controllers); a
0/1 map (success, held) not averaged over anything gets a yes/no legend, not a colour bar;
angle axes are ticked in multiples of pi.

Labels, units, values and angle ticks come from ``sweep.labels``, the one place for them
(``units_tex``, ``with_units``, ``axis_label``, ``value_text``, ``pi_axis`` are re-exported
here for the figure modules). Figures are ``matplotlib.figure.Figure`` objects (no pyplot
state), safe in any process.
"""

from __future__ import annotations

import math
import os
import textwrap
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from .config import ConfigError
from .labels import (
    axis_label,
    is_angle,
    number_text,
    pi_axis,
    point_texts,
    units_tex,
    value_text,
    with_units,
)

__all__ = [
    "SUCCESS_SHADED", "BasinMap", "axis_label", "basin_map", "basin_map_figure", "can_compare",
    "compare_figure", "compare_maps", "cost_figure", "cost_table", "facet_maps", "gain_dims",
    "map_notes", "map_title", "maps_figure", "open_store", "pareto_front", "parse_sel",
    "pi_axis", "selection_text", "time_history_figure", "units_tex", "value_text", "with_units",
]  # fmt: skip

#: variables shaded only where the point succeeded (their value describes the localization)
SUCCESS_SHADED = ("t_reach", "E_reach")


def _is_angle(ds: xr.Dataset, dim: str) -> bool:
    return is_angle(str(ds[dim].attrs.get("units", "")))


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
    value (never reached, not successful for SUCCESS_SHADED variables, or not done:
    ``any_done`` is False).

    ``selected`` holds the coordinate values taken, ``asked`` the --sel values asked for
    (they differ where the nearest value was taken); ``label`` names the panel (a facet
    value, "free system"); ``only_success`` marks a variable averaged over successful
    points only."""

    data: xr.DataArray
    any_done: xr.DataArray  # same dims: at least one point of the cell was computed
    x: str
    y: str | None
    var: str
    reduced: tuple[str, ...]
    selected: dict[str, float]
    n_missing: int
    asked: dict[str, float] | None = None
    label: str = ""
    only_success: bool = False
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


def _check_var(ds: xr.Dataset, var: str) -> None:
    if var not in ds.data_vars or var == "done":
        allowed = ", ".join(v for v in ds.data_vars if v != "done")
        raise ConfigError(f"--var {var!r}: not a variable of the store; allowed: {allowed}")


def _axes(ds, x, y, picks, exclude=()) -> tuple[str, str | None]:
    """The map's axes: the given ones, else E0 (or the first free dimension) and the next
    free dimension of more than one value (None: a 1-D profile)."""
    for flag, dim in (("--x", x), ("--y", y)):
        if dim is not None and dim not in ds.dims:
            raise ConfigError(f"{flag} {dim!r}: unknown dimension; allowed: {_dims_text(ds)}")
        if dim is not None and dim in picks:
            raise ConfigError(f"{flag} {dim!r}: {dim} is also given to --sel; drop one of them")
        if dim is not None and dim in exclude:
            raise ConfigError(f"{flag} {dim!r}: {dim} is also the --facet dimension; pick another")
    if x is not None and x == y:
        raise ConfigError(f"--y {y!r}: the same dimension as --x; pick another")
    free = [d for d in ds.dims if d not in picks and d not in exclude and ds.sizes[d] > 1]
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
    return x, y


def basin_map(
    ds: xr.Dataset,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: list[str] | None = None,
    var: str = "success",
    only_success: bool | None = None,
) -> BasinMap:
    """basin_map(ds, *, x, y, sel, var, only_success=None) -> BasinMap: the field of ``var``
    over (x, y).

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
    only_success : bool, optional
        Average ``var`` over successful points only (default: for SUCCESS_SHADED variables,
        t_reach and E_reach, whose value describes the localization).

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
    _check_var(ds, var)
    x, y = _axes(ds, x, y, picks)
    only = var in SUCCESS_SHADED if only_success is None else only_success
    only = only and "success" in ds.data_vars and var != "success"

    da = ds[var]
    done = ds["done"] if "done" in ds.data_vars else xr.ones_like(da, dtype=np.uint8)
    keep_mask = done == 1
    if only:
        keep_mask = keep_mask & (ds["success"] == 1)
    if picks:
        da = da.sel(picks, method="nearest")
        done = done.sel(picks, method="nearest")
        keep_mask = keep_mask.sel(picks, method="nearest")
    selected = {d: float(da[d].values) for d in picks}
    da = da.astype(np.float64).where(keep_mask)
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
    return BasinMap(
        data, any_done, x, y, var, reduced, selected, n_missing, asked=picks,
        only_success=only, fixed=fixed, reduced_sizes={d: int(ds.sizes[d]) for d in reduced},
    )  # fmt: skip


def facet_maps(
    ds: xr.Dataset,
    facet: str,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: list[str] | None = None,
    var: str = "success",
) -> list[BasinMap]:
    """facet_maps(ds, facet, *, x, y, sel, var) -> one BasinMap per value of ``facet``.

    Raises
    ------
    ConfigError
        Naming --facet: an unknown dimension, one that is --x, --y or in --sel, or one with
        a single value.
    """
    picks = parse_sel(sel or [], ds)
    if facet not in ds.dims:
        raise ConfigError(f"--facet {facet!r}: unknown dimension; allowed: {_dims_text(ds)}")
    if facet in picks or facet in (x, y):
        where = "--sel" if facet in picks else ("--x" if facet == x else "--y")
        raise ConfigError(f"--facet {facet!r}: {facet} is also given to {where}; drop one")
    if ds.sizes[facet] < 2:
        raise ConfigError(
            f"--facet {facet!r}: {facet} has one value in this store; facet a dimension of "
            f"several: {_dims_text(ds)}"
        )
    x, y = _axes(ds, x, y, picks, exclude=(facet,))
    units = ds[facet].attrs.get("units")
    out = []
    for v in np.asarray(ds[facet].values, np.float64):
        m = basin_map(ds, x=x, y=y, sel=[*(sel or []), f"{facet}={float(v)!r}"], var=var)
        m.asked = dict(picks)  # the facet value is exact: not a nearest match
        m.label = f"{facet} = {value_text(v, units)}"
        out.append(m)
    return out


def can_compare(ds: xr.Dataset, m: BasinMap) -> bool:
    """can_compare(ds, m) -> True when the store holds the free system (i0 = 0) and
    controlled points (i0 > 0), i0 is no axis of ``m``, and i0 is not selected at 0 (a
    selected i0 > 0 is the controlled side)."""
    if "i0" not in ds.dims or "i0" in (m.x, m.y):
        return False
    if "i0" in m.selected and m.selected["i0"] == 0.0:
        return False
    i0 = np.asarray(ds["i0"].values, np.float64)
    return bool(np.any(i0 == 0.0) and np.any(i0 > 0.0))


def compare_maps(
    ds: xr.Dataset,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: list[str] | None = None,
    var: str = "success",
) -> tuple[BasinMap, BasinMap]:
    """compare_maps(ds, *, x, y, sel, var) -> (free, controlled): the map at i0 = 0 and the
    controlled map: at the --sel i0 value if one is given (nearest, > 0), else over the
    store's i0 > 0 values (reduced over them like any other dimension).

    Raises
    ------
    ConfigError
        The store has no i0 = 0 or no i0 > 0 value, i0 is an axis, or i0 is selected at 0.
    """
    base = basin_map(ds, x=x, y=y, sel=sel, var=var)
    if not can_compare(ds, base):
        raise ConfigError(
            "--compare needs a store with i0 = 0 and i0 > 0 values and i0 neither an axis "
            f"nor selected at 0; this store has i0 = {np.asarray(ds['i0'].values).tolist()}"
        )
    i0 = np.asarray(ds["i0"].values, np.float64)
    others = [item for item in (sel or []) if item.partition("=")[0].strip() != "i0"]
    free = basin_map(ds, x=base.x, y=base.y, sel=[*others, "i0=0"], var=var)
    free.asked = {k: v for k, v in base.asked.items() if k != "i0"} if base.asked else {}
    free.label = "free system (i0 = 0 A)"
    if "i0" in base.selected:
        ctrl = base
        ctrl.label = f"controlled ({selection_text(ds, base, ['i0'])})"
        return free, ctrl
    ctrl = basin_map(ds.isel(i0=np.flatnonzero(i0 > 0.0)), x=base.x, y=base.y, sel=sel, var=var)
    values = ", ".join(f"{v:.4g}" for v in i0[i0 > 0.0])
    how = "mean over " if "i0" in ctrl.reduced else ""
    ctrl.label = f"controlled ({how}i0 = {values} A)"
    return free, ctrl


def _reduction_word(m: BasinMap) -> str:
    attrs = m.data.attrs
    if _is_boolean(attrs):
        return f"{m.var} fraction" if m.reduced else m.var
    if _is_code(attrs):
        return f"worst {m.var}" if m.reduced else m.var
    what = f"mean {m.var}" if m.reduced else m.var
    return f"{what} of successful points" if m.only_success else what


def selection_text(ds: xr.Dataset, m: BasinMap, dims: Sequence[str] | None = None) -> str:
    """selection_text(ds, m, dims=None) -> "i0 = 0.35 A (nearest to 0.3), P0 = 0": the fixed
    values (selected, or the store's only value; of ``dims``, default all) with their units,
    and the value asked for where the nearest one was taken."""
    parts = []
    for d, v in (m.fixed or m.selected).items():
        if dims is not None and d not in dims:
            continue
        text = f"{d} = {value_text(v, ds[d].attrs.get('units'))}"
        asked = (m.asked or {}).get(d)
        if asked is not None and not math.isclose(asked, v, rel_tol=1e-9, abs_tol=1e-12):
            text += f" (nearest to {number_text(asked, 6)})"
        parts.append(text)
    return ", ".join(parts)


def _reduced_text(m: BasinMap, dims: Sequence[str]) -> str:
    return ", ".join(f"{d} ({m.reduced_sizes.get(d, '?')} values)" for d in dims)


def run_text(ds: xr.Dataset) -> str:
    """run_text(ds) -> "full model, law feedback, small magnets" from the store's attributes."""
    a = ds.attrs
    run = [
        f"{a['model']} model" if a.get("model") else "",
        f"law {a['control_law']}" if a.get("control_law") else "",
        f"{a['magnets']} magnets" if a.get("magnets") else "",
    ]
    return ", ".join(r for r in run if r)


def map_title(ds: xr.Dataset, m: BasinMap, maps: Sequence[BasinMap] = ()) -> str:
    """map_title(ds, m, maps=()) -> what the panels show, one statement per line: the
    variable and its reduction over the dimensions averaged over (each with its number of
    values); "at" the fixed values with units (the value --sel took, and the value asked where
    the nearest was taken); the model, law and magnets; the points not done yet. With
    ``maps`` (all panels of a figure), only what every panel shares (a facet value or the
    free/controlled i0 is each panel's own title)."""
    maps = list(maps) or [m]
    reduced = [d for d in m.reduced if all(d in k.reduced for k in maps)]
    fixed = m.fixed or m.selected
    shared = [d for d in fixed if all((k.fixed or k.selected).get(d) == fixed[d] for k in maps)]
    lines = [_reduction_word(replace(m, reduced=tuple(reduced)))]
    if reduced:
        lines[0] += f" over {_reduced_text(m, reduced)}"
    sel = selection_text(ds, m, shared)
    if sel:
        lines.append(f"at {sel}")
    if run_text(ds):
        lines.append(run_text(ds))
    missing = max(k.n_missing for k in maps)
    if missing:
        lines.append(f"({missing} points not done yet)")
    return "\n".join(lines)


def _gain_dims() -> set[str]:
    """The dimensions that are control gains (a mean over them mixes different controllers)."""
    import kernels as K

    return set(K.gain_specs())


def map_notes(ds: xr.Dataset, m: BasinMap) -> list[str]:
    """map_notes(ds, m) -> console lines of what the map does not show: a "note:" for each
    --sel that took a nearest value, a "warning:" when it averages over dimensions (gains
    named: a mean over gains mixes different controllers)."""
    out = []
    for d, asked in (m.asked or {}).items():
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
        if m.only_success:
            how += " over successful points"
        msg = (
            f"warning: {m.var} is reduced to {how} over {_reduced_text(m, m.reduced)}, "
            "which are not on the axes"
        )
        if gains:
            are = "is a control gain" if len(gains) == 1 else "are control gains"
            msg += f"; {', '.join(gains)} {are}: the map mixes different controllers"
        msg += f"; pick values with --sel {m.reduced[0]}=VALUE or put them on --x/--y"
        out.append(msg)
    return out


def _colour_label(m: BasinMap) -> str:
    units = m.data.attrs.get("units", "")
    long_name = m.data.attrs.get("long_name", m.var)
    what = f"{m.var}: {long_name}"
    if m.reduced and _is_boolean(m.data.attrs):
        what = f"fraction of done points with {what}"
    elif m.only_success:
        what = f"{what}, mean of successful points"
    return "\n".join(textwrap.wrap(with_units(what, units), 50))


def _norm_kw(maps: list[BasinMap]) -> dict:
    """One colour scale for every panel: [0, 1] for fractions, the codes for flags, else
    the joint range of the panels' finite values."""
    attrs = maps[0].data.attrs
    if _is_boolean(attrs):
        return {"vmin": 0.0, "vmax": 1.0}
    if _is_code(attrs):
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
    v = np.sort(np.asarray(values, np.float64))
    if v.size < 3 or v[0] <= 0:
        return False
    dl = np.diff(np.log(v))
    return bool(np.allclose(dl, dl[0], rtol=1e-6) and not np.allclose(np.diff(v), v[1] - v[0]))


def _format_axis(ds: xr.Dataset, ax, dim: str, which: str, values: np.ndarray) -> None:
    axis = ax.xaxis if which == "x" else ax.yaxis
    (ax.set_xlabel if which == "x" else ax.set_ylabel)(axis_label(ds, dim, 45))
    if _is_log(values):
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    elif _is_angle(ds, dim):
        pi_axis(axis, float(np.min(values)), float(np.max(values)))


def _binary(m: BasinMap) -> bool:
    """A 0/1 map drawn as yes/no: a flag of values 0 and 1 not averaged over anything."""
    return _is_boolean(m.data.attrs) and not m.reduced


#: colours of the yes/no legend of a binary map: viridis' ends, as the fraction scale uses
_NO, _YES = "#440154", "#fde725"


def _draw_map(ds, ax, m: BasinMap, kw: dict, *, empty: str):
    """One panel: pcolormesh (or a line for 1-D maps); returns the mesh (None for 1-D) and
    the legend handles of the masked cells."""
    xv = np.asarray(m.data[m.x].values)
    handles: list = []
    if m.y is None:
        binary = _binary(m)
        ax.plot(xv, m.data.values, "o" if binary else "o-", label=m.label or m.var)
        if "vmin" in kw:
            lo, hi = (0.0, 1.0) if binary else (kw["vmin"], kw["vmax"])
            pad = 0.05 * (hi - lo)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(_colour_label(m))
        if binary:
            ax.set_yticks([0, 1], labels=["no", "yes"])
        _format_axis(ds, ax, m.x, "x", xv)
        ax.grid(alpha=0.3)
        return None, handles
    yv = np.asarray(m.data[m.y].values)
    mesh = ax.pcolormesh(xv, yv, np.ma.masked_invalid(m.data.values), shading="nearest", **kw)
    ax.set_facecolor("0.8")  # done, but no value (NaN)
    if np.isnan(m.data.values[m.any_done.values]).any():
        handles.append(Patch(facecolor="0.8", label=empty))
    not_done = ~m.any_done.values
    if not_done.any():
        white = ListedColormap(["white"])
        ax.pcolormesh(
            xv, yv, np.ma.masked_where(~not_done, not_done), cmap=white, shading="nearest"
        )
        handles.append(Patch(facecolor="white", edgecolor="0.5", label="not done"))
    _format_axis(ds, ax, m.x, "x", xv)
    _format_axis(ds, ax, m.y, "y", yv)
    return mesh, handles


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
    code = _is_code(m0.data.attrs)
    if code:
        kw["cmap"] = "viridis"
    binary = all(_binary(m) for m in maps)
    if binary:  # yes/no, a legend instead of a 0-1 colour bar
        kw = {"vmin": -0.5, "vmax": 1.5, "cmap": ListedColormap([_NO, _YES])}
    empty = "no successful point" if m0.only_success else "no value (NaN)"
    meshes, handles = [], {}
    if one_d and len(maps) > 1:  # profiles overlaid in one panel
        ax = axs[0]
        for m in maps:
            _draw_map(ds, ax, m, kw, empty=empty)
        ax.legend(fontsize="small", frameon=False)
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
        lim = 1.0 if _is_boolean(m0.data.attrs) else float(np.nanmax(np.abs(diff.values)) or 1.0)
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
    diff = two_d and _is_boolean(free.data.attrs)
    return maps_figure(ds, [free, controlled], difference=diff, title=title)


def basin_map_figure(ds: xr.Dataset, m: BasinMap, title: str | None = None) -> Figure:
    """basin_map_figure(ds, m, title=None) -> matplotlib Figure: pcolormesh of one BasinMap (a
    line for 1-D maps), axes labeled from the coordinates' long_name and typeset units (angles
    in multiples of pi), a colour bar from the variable's (flag meanings as ticks for status
    codes; a yes/no legend for a 0/1 map not averaged); ``title`` is a heading above the
    map's own title (``map_title``)."""
    return maps_figure(ds, [m], title=title)


# -- control cost ----------------------------------------------------------------------------


def gain_dims(ds: xr.Dataset) -> list[str]:
    """gain_dims(ds) -> the store's dimensions that are control gains (i0, eta, and any gain
    of a registered law swept as an extra dimension), in store order."""
    import kernels as K

    gains = K.gain_specs()
    return [d for d in ds.dims if d in gains]


def cost_table(ds: xr.Dataset, sel: list[str] | None = None) -> xr.Dataset:
    """cost_table(ds, sel=None) -> per gain setting: success rate and mean coil Joule energy.

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep store with ``success`` and ``coil_energy``.
    sel : list of str, optional
        "DIM=VALUE" picks (nearest) of the other dimensions before aggregating.

    Returns
    -------
    xarray.Dataset
        Over the gain dimensions of more than one value (``gain_dims``): ``success_rate``
        (fraction of done points that succeeded), ``coil_energy`` (J, mean over the
        successful points; NaN where none succeeded), ``n_done``, ``n_success``.

    Raises
    ------
    ConfigError
        A bad --sel, or a store without success or coil_energy.
    """
    for v in ("success", "coil_energy"):
        if v not in ds.data_vars:
            raise ConfigError(
                f"--cost: the store has no {v!r} variable; it needs success and coil_energy"
            )
    picks = parse_sel(sel or [], ds)
    if picks:
        ds = ds.sel(picks, method="nearest")
    gains = [d for d in gain_dims(ds) if d in ds.dims and ds.sizes[d] > 1]
    done = ds["done"] == 1 if "done" in ds.data_vars else xr.ones_like(ds["success"], dtype=bool)
    ok = done & (ds["success"] == 1)
    others = [d for d in ds["success"].dims if d not in gains]
    n_done = done.sum(others)
    n_ok = ok.sum(others)
    energy = ds["coil_energy"].astype(np.float64).where(ok).mean(others, skipna=True)
    out = xr.Dataset(
        {
            "success_rate": (n_ok / n_done.where(n_done > 0)).assign_attrs(
                units="1", long_name="success rate: fraction of done points that succeeded"
            ),
            "coil_energy": energy.assign_attrs(
                units="J", long_name="mean coil Joule energy of the successful points"
            ),
            "n_done": n_done,
            "n_success": n_ok,
        }
    ).compute()
    out.attrs["aggregated"] = ", ".join(d for d in others if ds.sizes.get(d, 1) > 1)
    out.attrs["selected"] = ", ".join(
        f"{d} = {value_text(float(ds[d].values), ds[d].attrs.get('units'))}" for d in picks
    )
    return out


def _gain_label(ds: xr.Dataset, point: dict[str, float]) -> str:
    return ", ".join(f"{d} = {value_text(v, ds[d].attrs.get('units'))}" for d, v in point.items())


def pareto_front(success: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """pareto_front(success, energy) -> indices of the settings no other beats: none has a
    success rate at least as high for less energy (or higher for as little), sorted by
    energy."""
    s, e = np.asarray(success, float), np.asarray(energy, float)
    idx = [
        i
        for i in range(s.size)
        if np.isfinite(s[i])
        and np.isfinite(e[i])
        and not np.any((s >= s[i]) & (e <= e[i]) & ((s > s[i]) | (e < e[i])))
    ]
    return np.asarray(sorted(idx, key=lambda i: e[i]), dtype=int)


def cost_figure(ds: xr.Dataset, table: xr.Dataset) -> Figure:
    """cost_figure(ds, table) -> Figure: success rate against the mean coil Joule energy of
    the successful points, one labelled marker per gain setting of ``cost_table`` (coloured by
    i0), the Pareto front (cheapest localization) joined, the free system (i0 = 0, no current)
    as a reference line; settings without a successful point are listed under the axes."""
    fig = Figure(figsize=(9.0, 6.4), layout="constrained")
    ax = fig.add_subplot()
    dims = list(table["success_rate"].dims)
    flat = table.stack(setting=dims) if dims else table.expand_dims(setting=[0])
    s = np.asarray(flat["success_rate"].values, float)
    e = np.asarray(flat["coil_energy"].values, float)
    points = [{d: float(flat[d].values[k]) for d in dims} for k in range(s.size)]
    free = np.array([p.get("i0", math.nan) == 0.0 for p in points], bool)
    drawn = ~free & np.isfinite(e) & (e > 0)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    i0s = sorted({p.get("i0", 0.0) for k, p in enumerate(points) if drawn[k]})
    handles: list = []
    for j, i0 in enumerate(i0s):
        handles.append(
            Line2D(
                [],
                [],
                marker="o",
                ls="",
                color=colours[j % len(colours)],
                label=f"i0 = {value_text(i0, ds['i0'].attrs.get('units'))}"
                if "i0" in dims
                else "gain setting",
            )
        )
    for k in np.flatnonzero(drawn):
        colour = colours[i0s.index(points[k].get("i0", 0.0)) % len(colours)]
        ax.plot(e[k], s[k], "o", color=colour, ms=7, zorder=3)
        ax.annotate(
            _gain_label(ds, points[k]),
            (e[k], s[k]),
            textcoords="offset points",
            xytext=(7, 5 if k % 2 else -12),
            fontsize="x-small",
        )
    front = pareto_front(np.where(drawn, s, np.nan), np.where(drawn, e, np.nan))
    if front.size > 1:
        ax.plot(e[front], s[front], "-", color="0.3", lw=1, zorder=2)
        handles.append(Line2D([], [], color="0.3", lw=1, label="Pareto front (cheapest)"))
    if free.any():
        k = int(np.flatnonzero(free)[0])  # every eta row of i0 = 0 is the same free system
        ax.axhline(s[k], color="tab:gray", ls="--", lw=1)
        handles.append(
            Line2D(
                [],
                [],
                color="tab:gray",
                ls="--",
                label=f"free system (i0 = 0, no current): {s[k]:.3f}",
            )
        )
    positive = e[drawn]
    if positive.size and positive.max() / positive.min() > 20:
        ax.set_xscale("log")
    ax.margins(x=0.18)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel(with_units("mean coil Joule energy of the successful points", "J"))
    ax.set_ylabel("success rate (fraction of done points)")
    ax.grid(alpha=0.3)
    nothing = [points[k] for k in range(s.size) if not free[k] and not drawn[k]]
    if nothing:
        text = "no successful point: " + "; ".join(_gain_label(ds, p) for p in nothing)
        handles.append(
            Patch(facecolor="none", edgecolor="none", label="\n".join(textwrap.wrap(text, 90)))
        )
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncol=min(len(handles), 3),
        fontsize="small",
        frameon=False,
    )
    title = "success rate against control cost per gain setting"
    if table.attrs.get("aggregated"):
        title += f"\nover {table.attrs['aggregated']}"
    if table.attrs.get("selected"):
        title += f" at {table.attrs['selected']}"
    law, model = ds.attrs.get("control_law"), ds.attrs.get("model")
    if law or model:
        title += f"\n{model} model, law {law}"
    ax.set_title(title, fontsize="medium")
    return fig


# -- time histories --------------------------------------------------------------------------


def _legend(ax) -> None:
    """A legend to the right of the panel, clear of the curves."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)


def magnetic_torques(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """magnetic_torques(ds) -> (tau1, tau2): the coil torques i_j M_mag(phi_j) of (1), (3)
    along a trajectory dataset, N m (positive current repels)."""
    import tomllib

    import kernels as K

    from .config import config_from_dict

    cfg = config_from_dict(tomllib.loads(ds.attrs["config"]))
    rig = K.PRESETS[cfg.model.magnets]
    over = {k: v for k, v in cfg.model.params.model_dump().items() if v is not None}
    rig = rig._replace(**over)
    a, b = float(rig.a), float(rig.b)

    def torque(phi, i):
        phi = np.asarray(phi, np.float64)
        return np.asarray(i, np.float64) * (2.0 * a / b) * np.exp(-(phi * phi) / b) * phi

    return torque(ds["phi1"].values, ds["i1"].values), torque(ds["phi2"].values, ds["i2"].values)


def _mark_times(axs, ds: xr.Dataset, t: np.ndarray) -> None:
    t_reach = float(ds["t_reach"]) if "t_reach" in ds else math.nan
    t_stop = float(ds["t_stop"]) if "t_stop" in ds else math.nan
    for a in axs:
        if math.isfinite(t_reach):
            a.axvline(t_reach, color="tab:red", lw=0.8, ls="--")
        if math.isfinite(t_stop) and t_stop < t[-1]:
            a.axvline(t_stop, color="0.4", lw=0.8, ls="-.")
        a.grid(alpha=0.3)


def _verdict(ds: xr.Dataset, t: np.ndarray) -> str:
    t_reach = float(ds["t_reach"]) if "t_reach" in ds else math.nan
    t_stop = float(ds["t_stop"]) if "t_stop" in ds else math.nan
    success = bool(ds.get("success", False))
    verdict = "success" if success else "no success"
    mark = f"t_reach = {t_reach:.4g} s (red)" if math.isfinite(t_reach) else "not reached"
    if math.isfinite(t_stop) and t_stop < t[-1]:
        status = int(ds.get("status", 0))
        if status:
            why = ds["status"].attrs.get("flag_meanings", "").split()[status].replace("_", " ")
        elif math.isfinite(t_reach) and not success:
            why = "hold lost"
        else:
            why = "energy floor"
        mark += f", stopped at t_stop = {t_stop:.4g} s (grey): {why}"
    return f"{verdict}: {mark}"


def time_history_figure(ds: xr.Dataset, compare: xr.Dataset | None = None) -> Figure:
    """time_history_figure(ds, compare=None) -> Figure in the spirit of the paper's Fig. 5.

    Parameters
    ----------
    ds : xarray.Dataset
        A trajectory dataset of ``sweep.simulate.simulate``.
    compare : xarray.Dataset, optional
        A second trajectory of the same case (the other model: the averaged one beside the
        full one), overlaid dashed on the slow quantities (currents, E, P, Q and P against Q).
        The fast quantities (torques, angles, configuration plane) are the first dataset's.

    Returns
    -------
    matplotlib.figure.Figure
        Left, against time: (a) coil currents, (b) magnetic torques i_j M_mag(phi_j) (N m),
        (c) angles, (d) E, (e) P, (f) Q; right: (g) the configuration plane (phi1, phi2)
        and (h) P against Q. The localization time t_reach and the stop time are marked,
        and the s_reach level of the target on P.
    """
    t = ds["t"].values
    name = {"full": "full model", "envelope": "averaged model", "epd": "averaged model (17)"}
    own = name.get(str(ds.attrs.get("model")), str(ds.attrs.get("model")))
    other = name.get(str(compare.attrs.get("model")), "") if compare is not None else ""
    fig = Figure(figsize=(12.5, 12.0), layout="constrained")
    gs = fig.add_gridspec(6, 2, width_ratios=(2.3, 1.0))
    left = [fig.add_subplot(gs[0, 0])]
    left += [fig.add_subplot(gs[k, 0], sharex=left[0]) for k in range(1, 6)]
    plane = fig.add_subplot(gs[0:3, 1])
    pq = fig.add_subplot(gs[3:6, 1])
    ax_i, ax_tau, ax_phi, ax_E, ax_P, ax_Q = left

    def overlay(ax, key, label, **kw):
        if compare is not None and key in compare:
            ax.plot(compare["t"].values, compare[key].values, ls="--", lw=1.2, label=label, **kw)

    ax_i.plot(t, ds["i1"].values, label="i1 (coil 1)", color="tab:blue")
    ax_i.plot(t, ds["i2"].values, label="i2 (coil 2)", color="tab:orange")
    overlay(ax_i, "i1", f"i1, {other}", color="navy")
    overlay(ax_i, "i2", f"i2, {other}", color="saddlebrown")
    ax_i.set_ylabel(with_units("(a) current", "A"))
    _legend(ax_i)

    has_angles = all(k in ds for k in ("phi1", "phi2"))
    if has_angles:
        tau1, tau2 = magnetic_torques(ds)
        ax_tau.plot(t, tau1, lw=0.6, label="coil 1 on pendulum 1", color="tab:blue")
        ax_tau.plot(t, tau2, lw=0.6, label="coil 2 on pendulum 2", color="tab:orange", alpha=0.8)
        ax_phi.plot(t, ds["phi1"].values, lw=0.6, label="phi1", color="tab:blue")
        ax_phi.plot(t, ds["phi2"].values, lw=0.6, label="phi2", color="tab:orange", alpha=0.8)
        _legend(ax_tau)
        _legend(ax_phi)
        plane.plot(ds["phi1"].values, ds["phi2"].values, lw=0.4, color="tab:purple")
        lim = 1.05 * float(np.nanmax(np.abs([ds["phi1"].values, ds["phi2"].values])))
        plane.set_xlim(-lim, lim)
        plane.set_ylim(-lim, lim)
    ax_tau.set_ylabel(with_units("(b) magnetic torque", "N m"))
    ax_phi.set_ylabel(with_units("(c) angle", "rad"))
    plane.set_aspect("equal")
    plane.set_xlabel(with_units("phi1", "rad"))
    plane.set_ylabel(with_units("phi2", "rad"))
    plane.set_title("(g) configuration plane", fontsize="medium")
    plane.grid(alpha=0.3)

    ax_E.plot(t, ds["E"].values, color="k", label=own)
    overlay(ax_E, "E", other, color="tab:red")
    ax_E.set_ylabel(with_units("(d) E", "rad2 s-2"))
    ax_E.set_ylim(bottom=0)
    _legend(ax_E)

    ax_P.plot(t, ds["P"].values, color="tab:green", label=f"P, {own}")
    overlay(ax_P, "P", f"P, {other}", color="darkgreen")
    s_reach = float(ds.attrs.get("s_reach", 0.9))
    target = int(ds.attrs.get("target", 2))
    level = -s_reach if target == 2 else s_reach
    ax_P.axhline(level, color="0.5", ls=":", lw=1, label=f"P = {level:g}\n(s_reach level)")
    ax_P.set_ylim(-1.05, 1.05)
    ax_P.set_ylabel("(e) P, energy\ndistribution")
    _legend(ax_P)

    ax_Q.plot(t, ds["Q"].values, color="tab:brown", lw=0.8, label=f"Q, {own}")
    overlay(ax_Q, "Q", f"Q, {other}", color="k")
    ax_Q.set_ylim(-1.05, 1.05)
    ax_Q.set_ylabel("(f) Q = cos(Delta),\ncoherency")
    ax_Q.set_xlabel(with_units("t", "s"))
    _legend(ax_Q)
    for a in left[:-1]:
        a.tick_params(labelbottom=False)

    pq.plot(ds["Q"].values, ds["P"].values, lw=0.6, color="tab:green", label=own)
    if compare is not None:
        pq.plot(compare["Q"].values, compare["P"].values, ls="--", lw=1.0, color="k", label=other)
    pq.plot(ds["Q"].values[:1], ds["P"].values[:1], "o", color="k", ms=5, label="start")
    pq.set_xlim(-1.05, 1.05)
    pq.set_ylim(-1.05, 1.05)
    pq.set_xlabel("Q = cos(Delta)")
    pq.set_ylabel("P")
    pq.set_aspect("equal")
    pq.set_title("(h) P against Q", fontsize="medium")
    pq.legend(fontsize="small", loc="best")
    pq.grid(alpha=0.3)

    _mark_times(left, ds, t)
    left[0].set_xlim(t[0], t[-1])
    state, gains = point_texts(ds.attrs)
    head = str(ds.attrs.get("title", "trajectory")).split("; ", 1)[0]
    if state:
        head += f"\n{state}; {gains}"
    head += f"\n{own}, {_verdict(ds, t)}"
    if compare is not None:
        head += f"\ndashed: {other}, {_verdict(compare, compare['t'].values)}"
    fig.suptitle(head, fontsize="medium")
    return fig
