"""One point of a sweep for `sweep simulate`: ``--point DIM=VALUE,...`` or ``--from-store
STORE --index ...``.

A point gives a value to every dimension of the config's grid (E0, P0, Delta0, the gains of
the law, any extra rig or gain dimension); ``point_config`` turns it into the config of that
one trajectory: [simulate] E0, P0, Delta0 from the point, each gain into [control] and each
rig value into [model.params], each realism setting into [realism] (and a spread into
[uncertainty.params]), so the trajectory is the one the sweep computes at that point (with the
gains of the point, not control.i0; the nominal rig of an uncertain sweep). A dimension the
point leaves out is taken from the grid where it has one value; a swept one must be given.

``--index`` names a point of a store by its position: one integer (the flat index in C
order over the store's dimensions, as ``numpy.unravel_index`` reads it) or DIM=K pairs
(0-based positions; a dimension left out must have one value).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ..config import Config, ConfigError, config_from_dict
from .labels import number_text


@dataclass(frozen=True)
class Point:
    """A resolved point: {dim: value} in store order, the notes to print (values off the
    grid), and for a store's point its flat index and the stored metric values."""

    values: dict[str, float]
    notes: tuple[str, ...] = ()
    index: int | None = None
    stored: dict[str, Any] = field(default_factory=dict)


def _pairs(text: str, option: str) -> list[tuple[str, str]]:
    items = [p.strip() for p in text.split(",") if p.strip()]
    if not items:
        raise ConfigError(f"{option} {text!r}: expected DIM=VALUE,DIM=VALUE,...")
    out = []
    for item in items:
        dim, eq, raw = item.partition("=")
        if not eq or not dim.strip() or not raw.strip():
            raise ConfigError(
                f"{option} {text!r}: {item!r} is not DIM=VALUE; e.g. "
                f"{option} E0=30,P0=0.02,Delta0=1.57,i0=0.2,eta=0.5"
            )
        out.append((dim.strip(), raw.strip()))
    seen = [d for d, _ in out]
    twice = sorted({d for d in seen if seen.count(d) > 1})
    if twice:
        raise ConfigError(f"{option} {text!r}: {twice[0]} is given twice; give it once")
    return out


def parse_point(text: str, cfg: Config) -> Point:
    """parse_point("E0=30,P0=0.02,...", cfg) -> Point of the config's grid dimensions.

    Raises
    ------
    ConfigError
        Naming --point: bad syntax, a dimension the grid does not have, a value that is not
        a number, a swept dimension left out.
    """
    coords = cfg.grid_coords()
    given: dict[str, float] = {}
    for dim, raw in _pairs(text, "--point"):
        if dim not in coords:
            raise ConfigError(
                f"--point {dim}={raw}: {dim} is not a dimension of this config's grid; "
                f"allowed: {', '.join(coords)}"
            )
        try:
            value = float(raw)
        except ValueError:
            raise ConfigError(f"--point {dim}={raw}: {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise ConfigError(f"--point {dim}={raw}: the value must be finite")
        given[dim] = value
    values: dict[str, float] = {}
    notes = []
    for dim, axis in coords.items():
        if dim in given:
            values[dim] = given[dim]
            near = axis[np.argmin(np.abs(axis - given[dim]))]
            if not np.isclose(near, given[dim], rtol=1e-12, atol=0):
                notes.append(
                    f"note: --point {dim} = {number_text(given[dim], 6)} is not a value of the "
                    f"grid (nearest {number_text(near, 6)}); simulating it as given"
                )
        elif axis.size == 1:
            values[dim] = float(axis[0])
        else:
            shown = ", ".join(number_text(v) for v in axis[:6]) + (", ..." if axis.size > 6 else "")
            raise ConfigError(
                f"--point {text!r} lacks {dim}: the grid sweeps {axis.size} values of it "
                f"({shown}); give {dim}=VALUE"
            )
    return Point(values, tuple(notes))


def store_point(store: str | Path, index: str) -> tuple[str, Point]:
    """store_point(store, index) -> (the store's config text, Point at ``index``).

    ``index``: a flat index, or DIM=K pairs (see the module docstring). The Point holds the
    store's own values of every metric at that point (``stored``; missing where not done).

    Raises
    ------
    ConfigError
        Naming --from-store or --index: not a sweep store, an index out of range, a DIM=K
        with an unknown dimension or a position out of range, a dimension left out that has
        several values.
    """
    from ..store.dataset import open_store

    try:
        ds = open_store(store)
    except ConfigError as err:
        raise ConfigError(f"--from-store: {err}") from None
    text = str(ds.attrs.get("config", ""))
    if "config_sha256" not in ds.attrs or not text:
        raise ConfigError(f"--from-store {str(store)!r}: not a `sweep run` store (no config)")
    dims = [d for d in ds["done"].dims]
    shape = tuple(ds.sizes[d] for d in dims)
    size = math.prod(shape)
    index = index.strip()
    if "=" not in index:
        try:
            flat = int(index)
        except ValueError:
            raise ConfigError(
                f"--index {index!r}: expected a point number 0..{size - 1} or DIM=K,... "
                f"(positions along {', '.join(dims)})"
            ) from None
        if not 0 <= flat < size:
            raise ConfigError(
                f"--index {flat}: out of range; the store has {size} points (0..{size - 1})"
            )
        pos = tuple(int(i) for i in np.unravel_index(flat, shape))
    else:
        given: dict[str, int] = {}
        for dim, raw in _pairs(index, "--index"):
            if dim not in dims:
                raise ConfigError(
                    f"--index {dim}={raw}: unknown dimension; allowed: "
                    + ", ".join(f"{d} ({ds.sizes[d]})" for d in dims)
                )
            try:
                k = int(raw)
            except ValueError:
                raise ConfigError(f"--index {dim}={raw}: {raw!r} is not an integer") from None
            if not 0 <= k < ds.sizes[dim]:
                raise ConfigError(
                    f"--index {dim}={k}: out of range; {dim} has {ds.sizes[dim]} values "
                    f"(0..{ds.sizes[dim] - 1})"
                )
            given[dim] = k
        left = [d for d in dims if d not in given and ds.sizes[d] > 1]
        if left:
            raise ConfigError(
                f"--index {index!r} lacks {left[0]} ({ds.sizes[left[0]]} values); give "
                f"{left[0]}=K or a point number"
            )
        pos = tuple(given.get(d, 0) for d in dims)
        flat = int(np.ravel_multi_index(pos, shape))
    values = {d: float(ds[d].values[k]) for d, k in zip(dims, pos, strict=True)}
    at = dict(zip(dims, pos, strict=True))
    point = ds.isel(at).load()
    stored = {name: point[name].values for name in point.data_vars}
    return text, Point(values, (), flat, stored)


def point_config(data: dict, point: Point) -> Config:
    """point_config(data, point) -> the validated config of the point's one trajectory.

    ``data``: the TOML data of the sweep's config (after --set). [simulate] takes E0, P0,
    Delta0 of the point (an angle form there is replaced), each gain goes to [control], each
    rig value to [model.params].

    Raises
    ------
    ConfigError
        Naming --point: a value the config's rules refuse (e.g. P0 > 1, i0 < 0).
    """
    import json

    data = json.loads(json.dumps(data))  # a deep copy of plain TOML data
    sim = {
        k: v
        for k, v in data.get("simulate", {}).items()
        if k not in ("E0", "P0", "Delta0", "phi1", "v1", "phi2", "v2")
    }
    from ..config import REALISM_DIMS, spread_dims

    gains = K.gain_specs()
    spreads = spread_dims()
    for dim, value in point.values.items():
        if dim in ("E0", "P0", "Delta0"):
            sim[dim] = value
        elif dim in gains:
            data.setdefault("control", {})[dim] = value
        elif dim in K.RIG_FIELDS:
            data.setdefault("model", {}).setdefault("params", {})[dim] = value
        elif dim in REALISM_DIMS:  # the point's realism setting
            data.setdefault("realism", {})[dim] = value
        elif dim in spreads:  # the point's spread (simulate runs the nominal rig)
            param, kind = dim.rsplit("_", 1)
            params = data.setdefault("uncertainty", {}).setdefault("params", {})
            params[param] = {**params.get(param, {}), kind: value}
    data["simulate"] = sim
    try:
        return config_from_dict(data)
    except ConfigError as err:
        given = ",".join(f"{k}={number_text(v, 8)}" for k, v in point.values.items())
        raise ConfigError(f"--point {given}: {err}") from None


def store_config_data(text: str, overrides: list[str]) -> dict:
    """The TOML data of a store's config text with --set overrides applied."""
    from ..config import apply_overrides

    return apply_overrides(tomllib.loads(text), overrides)
