"""``sweep.open`` and the ``ds.magpend`` accessor: the config parsed back, the CLI's maps,
success rates with Wilson intervals over the computed points only, and the share done."""

from __future__ import annotations

import os
import sys
import tomllib
from collections.abc import Sequence

import numpy as np
import xarray as xr

from ..config import Config, ConfigError, config_from_dict
from ..engine.lanes import wilson


def open(store: str | os.PathLike) -> xr.Dataset:
    """open(store) -> the store as a lazy xarray.Dataset (``ds.magpend.config`` is its
    Config); metrics of a point not computed are NaN (the flags' fill 255 is decoded).

    Raises
    ------
    ConfigError
        A missing path, no zarr sweep store, or a config that is not the one its
        ``config_sha256`` names.
    """
    from ..store.dataset import open_store

    return open_store(store)


def show_figures_in_ipython() -> None:
    """In an IPython session (Jupyter), show a ``matplotlib.figure.Figure`` as PNG when it is
    a cell's value: the views make figures without pyplot, which IPython would show as text."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    if shell is None:
        return
    from IPython.core.pylabtools import print_figure
    from matplotlib.figure import Figure

    png = shell.display_formatter.formatters["image/png"]
    png.for_type(Figure, lambda fig: print_figure(fig, "png", bbox_inches="tight"))


def _sel_items(sel: dict[str, float] | Sequence[str] | None) -> list[str]:
    """``sel`` as the CLI's --sel items: {"i0": 0.35} or ["i0=0.35"]."""
    if sel is None:
        return []
    if isinstance(sel, dict):
        return [f"{k}={float(v)!r}" for k, v in sel.items()]
    return [str(s) for s in sel]


@xr.register_dataset_accessor("magpend")
class MagpendAccessor:
    """``ds.magpend``: a sweep store's Dataset (``sweep.run``, ``sweep.open``)."""

    def __init__(self, ds: xr.Dataset):
        self._ds = ds

    @property
    def config(self) -> Config:
        """The store's config (its ``config`` attribute, validated)."""
        text = self._ds.attrs.get("config")
        if not text:
            raise ConfigError("this Dataset has no 'config' attribute: not a sweep store's")
        return config_from_dict(tomllib.loads(text))

    @property
    def done_fraction(self) -> float:
        """The share of the grid's points computed (``done`` == 1)."""
        return float((self._ds["done"] == 1).mean())

    def success_rate(self, over: Sequence[str] | str | None = None, var: str | None = None):
        """success_rate(over=None, var=None) -> Dataset of ``rate``, its 95 % Wilson interval
        ``lo``, ``hi`` and the trajectories ``n`` behind it, reduced over the dimensions
        ``over`` (default all).

        Only computed points count (a fill or NaN is no failure). ``var`` defaults to
        ``success_prob`` in an uncertain sweep's store (each point counts as its samples,
        the pooled interval), else ``success``; any 0/1 variable (``held``: given reached)
        works.
        """
        ds = self._ds
        var = var or ("success_prob" if "success_prob" in ds.data_vars else "success")
        if var not in ds.data_vars:
            allowed = ", ".join(v for v in ds.data_vars if v != "done")
            raise ConfigError(f"var={var!r}: not a variable of the store; allowed: {allowed}")
        dims = [over] if isinstance(over, str) else list(over if over is not None else ds[var].dims)
        bad = [d for d in dims if d not in ds[var].dims]
        if bad:
            raise ConfigError(
                f"over={bad[0]!r}: not a dimension of {var}; allowed: {', '.join(ds[var].dims)}"
            )
        x = ds[var]
        fill = x.attrs.get("_FillValue")  # a store opened undecoded (mask_and_scale=False)
        x = x.astype(np.float64) if fill is None else x.where(x != fill).astype(np.float64)
        done = ds.get("done")
        if done is not None and set(done.dims) <= set(x.dims):
            x = x.where(done == 1)
        samples = int(ds.attrs.get("samples", 1)) if var == "success_prob" else 1
        x = x.drop_attrs()
        k = (x * samples).sum(dims, skipna=True).compute()
        n = (x.notnull().sum(dims) * samples).compute()
        lo, hi = wilson(k.values, np.maximum(n.values, 1))
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = k / n
        empty = n.values == 0
        out = xr.Dataset(
            {
                "rate": rate,
                "lo": (rate.dims, np.where(empty, np.nan, lo)),
                "hi": (rate.dims, np.where(empty, np.nan, hi)),
                "n": n.astype(np.int64),
            },
            coords=rate.coords,
        )
        out.attrs = {"variable": var, "over": list(dims), "interval": "95 % Wilson"}
        return out

    def plot(
        self,
        x: str | None = None,
        y: str | None = None,
        *,
        sel: dict[str, float] | Sequence[str] | None = None,
        var: str | None = None,
        facet: str | None = None,
        compare: bool = True,
        title: str | None = None,
    ):
        """plot(x=None, y=None, *, sel, var, facet, compare=True, title) -> the Figure of
        `sweep plot` with the same arguments (its titles, notes and free-vs-controlled
        panels); ``y="none"``: a 1-D profile."""
        from ..views.storefig import store_figure

        fig, _kind, _notes, _m = store_figure(
            self._ds, x=x, y=y, sel=_sel_items(sel), var=var, facet=facet, compare=compare,
            title=title,
        )  # fmt: skip
        show_figures_in_ipython()
        return fig

    def free_vs_controlled(
        self,
        x: str | None = None,
        y: str | None = None,
        *,
        sel: dict[str, float] | Sequence[str] | None = None,
        var: str = "success",
    ) -> xr.Dataset:
        """free_vs_controlled(x, y, *, sel, var) -> Dataset of the maps ``free`` (the law's
        off gains: i0 = 0) and ``controlled`` (`sweep plot`'s two panels), each with its
        label as an attribute and ``gain`` the difference."""
        from ..views.maps import compare_maps

        free, ctrl = compare_maps(self._ds, x=x, y=y, sel=_sel_items(sel), var=var)
        a = free.data.drop_vars([c for c in free.data.coords if c not in free.data.dims])
        b = ctrl.data.drop_vars([c for c in ctrl.data.coords if c not in ctrl.data.dims])
        out = xr.Dataset({"free": a, "controlled": b, "gain": b - a})
        out["free"].attrs = {**free.data.attrs, "label": free.label}
        out["controlled"].attrs = {**ctrl.data.attrs, "label": ctrl.label}
        return out
