"""A store as an xarray Dataset, and selections of its coordinates (``--sel DIM=VALUE``)."""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import xarray as xr

from ..config import ConfigError, closest
from .inspect import check_config


def open_store(store: str | os.PathLike) -> xr.Dataset:
    """open_store(path) -> xarray.Dataset of a sweep store (``xr.open_zarr``, lazy).

    Raises
    ------
    ConfigError
        The path is missing or not a zarr store, or its ``config`` attribute is not the
        config its ``config_sha256`` names (``inspect.check_config``).
    """
    import xarray as xr

    path = Path(store)
    if not path.exists():
        raise ConfigError(f"store {str(path)!r} does not exist; give the path of a sweep store")
    try:
        with warnings.catch_warnings():  # a store without consolidated metadata still opens
            warnings.filterwarnings("ignore", message="Failed to open Zarr store with consolidated")
            ds = xr.open_zarr(path)
    except Exception as err:
        raise ConfigError(
            f"store {str(path)!r} is not a zarr sweep store ({type(err).__name__})"
        ) from None
    check_config(path, dict(ds.attrs))
    return ds


def dims_text(ds: xr.Dataset) -> str:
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
            guess = closest(dim, list(ds.dims))
            hint = f"did you mean {guess!r}? " if guess else ""
            raise ConfigError(
                f"--sel {item!r}: unknown dimension {dim!r}; {hint}allowed: {dims_text(ds)}"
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
