"""The figure `sweep plot` draws of a store (and ``ds.magpend.plot``): one map, the free
system beside the controlled one, or one panel per value of a facet dimension."""

from __future__ import annotations

from collections.abc import Sequence

import xarray as xr
from matplotlib.figure import Figure

from .maps import BasinMap, basin_map, can_compare, compare_maps, facet_maps, map_notes
from .plots import compare_figure, maps_figure


def store_figure(
    ds: xr.Dataset,
    *,
    x: str | None = None,
    y: str | None = None,
    sel: Sequence[str] = (),
    var: str | None = None,
    facet: str | None = None,
    compare: bool = True,
    title: str | None = None,
) -> tuple[Figure, str, list[str], BasinMap]:
    """store_figure(ds, *, x, y, sel, var, facet, compare, title) -> (figure, what it is,
    the notes to print, the map drawn: the controlled one of a comparison, the first facet).

    ``var`` defaults to success_prob in an uncertain sweep's store, else success. The free
    system is drawn beside the controlled map when ``compare`` and the store holds both
    (``maps.can_compare``).

    Raises
    ------
    ConfigError
        An unknown dimension or variable, an axis also selected, nothing left to map.
    """
    sel = list(sel)
    if var is None:
        var = "success_prob" if "success_prob" in ds.data_vars else "success"
    if facet:
        maps = facet_maps(ds, facet, x=x, y=y, sel=sel, var=var)
        fig = maps_figure(ds, maps, title=title)
        return fig, f"{len(maps)} panels", map_notes(ds, maps[0]), maps[0]
    m = basin_map(ds, x=x, y=y, sel=sel, var=var)
    if compare and can_compare(ds, m):
        y = m.y or "none"  # a profile stays a profile
        free, ctrl = compare_maps(ds, x=m.x, y=y, sel=sel, var=var)
        fig = compare_figure(ds, free, ctrl, title=title)
        return fig, "free vs controlled", map_notes(ds, ctrl), ctrl
    return maps_figure(ds, [m], title=title), "map", map_notes(ds, m), m
