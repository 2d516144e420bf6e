"""The control-cost view (`sweep plot --cost`): success rate against the mean coil Joule
energy of the successful points, one point per gain setting, and the Pareto front."""

from __future__ import annotations

import textwrap

import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ..config.errors import ConfigError
from ..store.dataset import parse_sel
from .labels import value_text, with_units
from .maps import free_gains
from .placement import place_labels
from .study import study_lines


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


def cost_figure(ds: xr.Dataset, table: xr.Dataset, heading: str | None = None) -> Figure:
    """cost_figure(ds, table, heading=None) -> Figure (``heading``: a line above it):
    success rate against the mean coil Joule energy of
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
    off = free_gains(ds)
    free = np.array([bool(off) and all(p.get(g) == v for g, v in off.items()) for p in points])
    drawn = ~free & np.isfinite(e) & (e > 0)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    # colour by the gain that switches the law off (i0), else by the first gain swept
    key = next((g for g in off if g in dims), dims[0] if dims else None)
    levels = sorted({p.get(key, 0.0) for k, p in enumerate(points) if drawn[k]})
    handles: list = []
    for j, level in enumerate(levels):
        handles.append(
            Line2D(
                [],
                [],
                marker="o",
                ls="",
                color=colours[j % len(colours)],
                label=f"{key} = {value_text(level, ds[key].attrs.get('units'))}"
                if key is not None
                else "gain setting",
            )
        )
    for k in np.flatnonzero(drawn):
        colour = colours[levels.index(points[k].get(key, 0.0)) % len(colours)]
        ax.plot(e[k], s[k], "o", color=colour, ms=7, zorder=3)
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
                label=f"free system ({_gain_label(ds, off)}, no current): {s[k]:.3f}",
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
    for line in study_lines(ds.attrs):
        title += f"\n{line}"
    ax.set_title(title, fontsize="medium")
    if heading:
        fig.suptitle(heading)
    # last: the labels are placed once the layout has settled, clear of each other
    shown = np.flatnonzero(drawn)
    place_labels(
        ax,
        [(e[k], s[k]) for k in shown],
        [_gain_label(ds, points[k]) for k in shown],
        fontsize="x-small",
    )
    return fig
