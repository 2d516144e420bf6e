"""Basin maps from a sweep store: what a map shows and what it averages over.

``basin_map(ds, x=, y=, sel=, var=)`` picks the --sel values (nearest), masks points not done,
reduces every other dimension of size > 1 by the mean over its done points and returns the
2-D (or 1-D) field with a description of the reduction; ``t_reach`` and ``E_reach`` are shaded
inside the success region (successful points only); ``y="none"`` gives a 1-D profile along x
with every other dimension reduced, and a probability with a Wilson interval (``success_prob``
of an uncertain sweep) comes with its 95 % band. ``facet_maps`` gives one map per value of a
dimension, ``compare_maps`` the free system (the law's off gains, ``free_gains``: i0 = 0)
beside the controlled one.

A map never misleads about what it shows: an axis needs several values (a one-value axis is
refused); the title names every dimension averaged over (with its number of values) and every
fixed value with its units (selected, or the store's only value; the nearest value taken by
--sel, and what was asked), the model, law and magnets; ``map_notes`` gives the same as
console lines (a warning when control gains are averaged over: that mixes different
controllers).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import xarray as xr

from ..config.errors import ConfigError
from ..store.dataset import dims_text, parse_sel
from .labels import is_angle, number_text, value_text
from .study import study_lines

#: variables shaded only where the point succeeded (their value describes the localization)
SUCCESS_SHADED = ("t_reach", "E_reach")


def is_angle_dim(ds: xr.Dataset, dim: str) -> bool:
    return is_angle(str(ds[dim].attrs.get("units", "")))


def is_boolean(attrs) -> bool:
    """A 0/1 flag variable (success, held): reduced by the mean (a fraction)."""
    return [int(v) for v in attrs.get("flag_values", [])] == [0, 1]


def is_code(attrs) -> bool:
    """A flag variable of several codes (status): reduced by its largest value (the worst)."""
    return "flag_values" in attrs and not is_boolean(attrs)


def is_fraction(attrs) -> bool:
    """A probability (valid_range [0, 1], e.g. success_prob): drawn on a 0..1 scale."""
    return [float(v) for v in attrs.get("valid_range", [])] == [0.0, 1.0]


#: the trailing dimension of a metric kept per sampled rig (sweep.store.SAMPLE): never an
#: axis picked by default (only when asked for)
SAMPLE_DIM = "sample"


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
    #: (lo, hi) of a probability's 95 % interval along x (1-D maps of success_prob): the
    #: stored Wilson interval, or the pooled one over the reduced points (sweep.engine.lanes)
    band: tuple[xr.DataArray, xr.DataArray] | None = None
    #: bool, same dims as ``data``: a cell holding a point whose label is not certified at
    #: two steps (a coarse-screen multi-fidelity store's step_certified != 1); None: no such
    #: variable
    uncertified: xr.DataArray | None = None


def _check_var(ds: xr.Dataset, var: str) -> None:
    if var not in ds.data_vars or var == "done":
        allowed = ", ".join(v for v in ds.data_vars if v != "done")
        raise ConfigError(f"--var {var!r}: not a variable of the store; allowed: {allowed}")


def _axes(ds, x, y, picks, exclude=()) -> tuple[str, str | None]:
    """The map's axes: the given ones, else E0 (or the first free dimension) and the next
    free dimension of more than one value (None: a 1-D profile; y = "none" asks for one)."""
    profile = y is not None and y.lower() == "none"
    if profile:
        y = None
    for flag, dim in (("--x", x), ("--y", y)):
        if dim is not None and dim not in ds.dims:
            raise ConfigError(f"{flag} {dim!r}: unknown dimension; allowed: {dims_text(ds)}")
        if dim is not None and dim in picks:
            raise ConfigError(f"{flag} {dim!r}: {dim} is also given to --sel; drop one of them")
        if dim is not None and dim in exclude:
            raise ConfigError(f"{flag} {dim!r}: {dim} is also the --facet dimension; pick another")
    if x is not None and x == y:
        raise ConfigError(f"--y {y!r}: the same dimension as --x; pick another")
    free = [d for d in ds.dims if d not in picks and d not in exclude and ds.sizes[d] > 1]
    auto = [d for d in free if d != SAMPLE_DIM]  # a default axis is a grid dimension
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
            f"({dims_text(ds)}); drop a --sel"
        )
    if x is None:
        x = "E0" if "E0" in auto else (auto or free)[0]
        if x == y:
            x = next((d for d in auto if d != y), x)
    if y is None and not profile:
        y = next((d for d in auto if d != x), None)
    return x, y


def basin_map(
    ds: xr.Dataset,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: list[str] | None = None,
    var: str = "success",
    only_success: bool | None = None,
    where: xr.DataArray | None = None,
) -> BasinMap:
    """basin_map(ds, *, x, y, sel, var, only_success=None, where=None) -> BasinMap: the field
    of ``var`` over (x, y).

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep store (``open_store``).
    x, y : str, optional
        Dimensions. Defaults: x = E0 (or the first dimension with more than one value if E0
        has one), y = the first other dimension with more than one value (None gives a 1-D
        profile). y = "none": a 1-D profile along x, every other dimension reduced.
    sel : list of str, optional
        "DIM=VALUE" picks (nearest value).
    var : str
        A data variable other than ``done``.
    only_success : bool, optional
        Average ``var`` over successful points only (default: for SUCCESS_SHADED variables,
        t_reach and E_reach, whose value describes the localization).
    where : xarray.DataArray of bool, optional
        Only the points where it holds enter the map (the others are left out, not missing).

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
    if where is not None:
        keep_mask = keep_mask & where
    if picks:
        da = da.sel(picks, method="nearest")
        done = done.sel(picks, method="nearest")
        keep_mask = keep_mask.sel(picks, method="nearest")
    selected = {d: float(da[d].values) for d in picks}
    da = da.astype(np.float64).where(keep_mask)
    reduced = tuple(d for d in da.dims if d not in (x, y) and da.sizes[d] > 1)
    keep = (y, x) if y is not None else (x,)

    def to_map(a: xr.DataArray, how: str) -> xr.DataArray:
        dims = [d for d in reduced if d in a.dims]  # done has no sample dimension
        if dims:
            a = getattr(a, how)(dims, skipna=True)
        a = a.squeeze([d for d in a.dims if d not in keep], drop=True)
        return a.transpose(*keep).compute()

    data = to_map(da, "max" if is_code(ds[var].attrs) else "mean")
    data.attrs = dict(ds[var].attrs)
    any_done = to_map(done, "max") == 1
    n_missing = int((done == 0).sum().compute())
    band = None
    ancillary = str(ds[var].attrs.get("ancillary_variables", "")).split()
    if y is None and len(ancillary) == 2 and all(a in ds.data_vars for a in ancillary):
        if not reduced:  # one point per x: its own Wilson interval
            lo, hi = (
                to_map(ds[a].sel(picks, method="nearest") if picks else ds[a], "mean")
                for a in ancillary
            )
            band = (lo.where(any_done), hi.where(any_done))
        elif "samples" in ds.attrs:  # the pooled interval of every sampled rig of the x cell
            from ..engine.lanes import wilson

            n_done = to_map((done == 1).astype(np.float64), "sum")
            trials = n_done * int(ds.attrs["samples"])
            k = (data * trials).round()
            lo, hi = wilson(k.values, np.maximum(trials.values, 1))
            band = (k.copy(data=lo).where(any_done), k.copy(data=hi).where(any_done))
    uncertified = None
    if "step_certified" in ds.data_vars and var != "step_certified":
        cert = ds["step_certified"].sel(picks, method="nearest") if picks else ds["step_certified"]
        flagged = ((cert != 1) & keep_mask).astype(np.float64)
        uncertified = to_map(flagged, "max") > 0
    single = {d: float(np.ravel(ds[d].values)[0]) for d in ds.dims if ds.sizes[d] == 1}
    fixed = {d: selected.get(d, single.get(d)) for d in ds.dims if d in selected or d in single}
    return BasinMap(
        data, any_done, x, y, var, reduced, selected, n_missing, asked=picks,
        only_success=only, fixed=fixed, reduced_sizes={d: int(ds.sizes[d]) for d in reduced},
        band=band, uncertified=uncertified,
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
        raise ConfigError(f"--facet {facet!r}: unknown dimension; allowed: {dims_text(ds)}")
    if facet in picks or facet in (x, y):
        where = "--sel" if facet in picks else ("--x" if facet == x else "--y")
        raise ConfigError(f"--facet {facet!r}: {facet} is also given to {where}; drop one")
    if ds.sizes[facet] < 2:
        raise ConfigError(
            f"--facet {facet!r}: {facet} has one value in this store; facet a dimension of "
            f"several: {dims_text(ds)}"
        )
    x, y = _axes(ds, x, y, picks, exclude=(facet,))
    units = ds[facet].attrs.get("units")
    out = []
    for v in np.asarray(ds[facet].values, np.float64):
        m = basin_map(ds, x=x, y=y or "none", sel=[*(sel or []), f"{facet}={float(v)!r}"], var=var)
        m.asked = dict(picks)  # the facet value is exact: not a nearest match
        m.label = f"{facet} = {value_text(v, units)}"
        out.append(m)
    return out


def free_gains(ds: xr.Dataset) -> dict[str, float]:
    """free_gains(ds) -> the gains at which the store's law commands no current (its record's
    ``off``: i0 = 0 for the feedback laws, A = B = 0 for the open loop), those the store has
    as dimensions; {} where its law has none or is not registered here."""
    import kernels as K

    law = K.LAWS.get(str(ds.attrs.get("control_law")))
    off = dict(law.off) if law is not None else {}
    return off if off and all(g in ds.dims for g in off) else {}


def _controlled(ds: xr.Dataset, off: dict[str, float]) -> xr.DataArray:
    """Over the gain dimensions of ``off``: True where some gain differs from its off value."""
    mask = None
    for g, v in off.items():
        m = ds[g] != v
        mask = m if mask is None else mask | m
    return mask


def can_compare(ds: xr.Dataset, m: BasinMap) -> bool:
    """can_compare(ds, m) -> True when the store holds the free system (the law's off gains,
    ``free_gains``) and controlled points, none of those gains is an axis of ``m``, and they
    are not all selected at their off values (a selected controlled value is the controlled
    side)."""
    off = free_gains(ds)
    if not off or any(g in (m.x, m.y) for g in off):
        return False
    if all(g in m.selected and m.selected[g] == v for g, v in off.items()):
        return False
    at_off = all(np.any(np.asarray(ds[g].values, np.float64) == v) for g, v in off.items())
    return bool(at_off and _controlled(ds, off).any())


def compare_maps(
    ds: xr.Dataset,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: list[str] | None = None,
    var: str = "success",
) -> tuple[BasinMap, BasinMap]:
    """compare_maps(ds, *, x, y, sel, var) -> (free, controlled): the map at the law's off
    gains (``free_gains``: i0 = 0) and the controlled map: at the --sel values of those gains
    if given (nearest), else over every controlled setting of the store (reduced over them
    like any other dimension).

    Raises
    ------
    ConfigError
        The store has no free or no controlled setting, a gain is an axis, or the gains are
        selected at their off values.
    """
    base = basin_map(ds, x=x, y=y, sel=sel, var=var)
    off = free_gains(ds)
    if not can_compare(ds, base):
        has = "; ".join(f"{g} = {np.asarray(ds[g].values).tolist()}" for g in off if g in ds)
        need = " and ".join(f"{g} = {v:g}" for g, v in off.items()) or "a law with a free system"
        raise ConfigError(
            f"--compare needs a store with the free system ({need}) and controlled points, "
            f"its gains neither an axis nor selected at their off values; this store has {has}"
        )
    units = {g: ds[g].attrs.get("units") for g in off}
    named = set(off)
    others = [item for item in (sel or []) if item.partition("=")[0].strip() not in named]
    y = base.y or "none"  # a profile stays a profile
    free = basin_map(ds, x=base.x, y=y, sel=[*others, *(f"{g}={v!r}" for g, v in off.items())],
                     var=var)  # fmt: skip
    free.asked = {k: v for k, v in base.asked.items() if k not in named} if base.asked else {}
    free.label = "free system (" + ", ".join(f"{g} = {value_text(v, units[g])}"
                                             for g, v in off.items()) + ")"  # fmt: skip
    if any(g in base.selected for g in off):
        ctrl = base
        ctrl.label = f"controlled ({selection_text(ds, base, list(off))})"
        return free, ctrl
    if len(off) == 1:
        ((g, v),) = off.items()
        vals = np.asarray(ds[g].values, np.float64)
        ctrl = basin_map(ds.isel({g: np.flatnonzero(vals != v)}), x=base.x, y=y, sel=sel, var=var)
        values = ", ".join(f"{w:.4g}" for w in vals[vals != v])
        how = "mean over " if g in ctrl.reduced else ""
        unit = f" {units[g]}" if units[g] and units[g] != "1" else ""
        ctrl.label = f"controlled ({how}{g} = {values}{unit})"
        return free, ctrl
    ctrl = basin_map(ds, x=base.x, y=y, sel=sel, var=var, where=_controlled(ds, off))
    ctrl.label = (
        "controlled (mean over the settings of "
        + ", ".join(off)
        + " but "
        + ", ".join(f"{g} = {value_text(v, units[g])}" for g, v in off.items())
        + ")"
    )
    return free, ctrl


def reduction_word(m: BasinMap) -> str:
    attrs = m.data.attrs
    if is_boolean(attrs):
        return f"{m.var} fraction" if m.reduced else m.var
    if is_code(attrs):
        return f"worst {m.var}" if m.reduced else m.var
    what = f"mean {m.var}" if m.reduced else m.var
    return f"{what} of successful points" if m.only_success else what


def selection_text(ds: xr.Dataset, m: BasinMap, dims: Sequence[str] | None = None) -> str:
    """selection_text(ds, m, dims=None) -> "i0 = 0.35 A (nearest to 0.3), P0 = 0": the fixed
    values (selected, or the store's only value; of ``dims``, default all) with their units,
    and the value asked for where the nearest one was taken."""
    parts = []
    unused = unused_gains(ds)
    for d, v in (m.fixed or m.selected).items():
        if (dims is not None and d not in dims) or (d in unused and d not in m.selected):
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
    sampled = str(ds.attrs.get("sampling_dims", "")).split()  # [sampling]: no fixed value
    shared = [d for d in shared if d not in sampled]
    lines = [reduction_word(replace(m, reduced=tuple(reduced)))]
    if reduced:
        lines[0] += f" over {_reduced_text(m, reduced)}"
    if sampled:
        n = ds.sizes.get("sample", "?")
        lines.append(f"over {n} sampled initial states, {ds.attrs.get('sampling_region', '')}")
    sel = selection_text(ds, m, shared)
    if sel:
        lines.append(f"at {sel}")
    if run_text(ds):
        lines.append(run_text(ds))
    lines += study_lines(ds.attrs)  # the spreads, rigs and realism of a robustness study
    missing = max(k.n_missing for k in maps)
    if missing:
        lines.append(f"({missing} points not done yet)")
    return "\n".join(lines)


def mixed_gains(ds: xr.Dataset, m: BasinMap) -> list[str]:
    """The gains of the store's law that ``m`` averages over with more than one value (a
    map that mixes different controllers)."""
    used = registered_gains() - unused_gains(ds)
    return [d for d in m.reduced if d in used and ds.sizes.get(d, 1) > 1]


def unused_gains(ds: xr.Dataset) -> set[str]:
    """The store's dimensions that are gains its law does not read (another law's gain,
    given one value): a title does not name them."""
    import kernels as K

    law = K.LAWS.get(str(ds.attrs.get("control_law")))
    if law is None:
        return set()
    return {d for d in ds.dims if d in K.gain_specs() and d not in law.gain_names}


def registered_gains() -> set[str]:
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
        gains = [d for d in m.reduced if d in registered_gains()]
        how = "the largest value (worst code)" if is_code(m.data.attrs) else "the mean"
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
