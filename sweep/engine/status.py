"""`sweep status`: what a store holds, read back from its own attributes and chunks."""

from __future__ import annotations

import shlex
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ..config import INITIAL_DIMS, ConfigError, config_from_dict, law_dims
from ..store import (
    DONE,
    Grid,
    chunks_done,
    inspect_store,
    open_group,
    quick_check,
    read_chunks,
    verified_variables,
)
from .environment import status_lines as environment_lines
from .lanes import wilson
from .products import SWEEP, Product, product_for
from .reasons import reason_lines

#: sections of `sweep status` that tools of the layers above add to a store (certify's and
#: refine's annotations): name -> ``lines(group, grid) -> list of str``, printed last
STATUS_SECTIONS: dict[str, Callable[..., list[str]]] = {}


def register_status_section(name: str, lines: Callable[..., list[str]]) -> None:
    """register_status_section(name, lines): ``lines(group, grid)`` are printed at the end of
    `sweep status` of every store (an empty list prints nothing)."""
    STATUS_SECTIONS[name] = lines


def status_text(store: str | Path) -> str:
    """status_text(store) -> the report of `sweep status` as text.

    Progress, fingerprint, model and law, the success share and status breakdown, success
    by the law's gains, and one line per metric variable read from its own CF attributes;
    only done points enter the fractions. Chunks that cannot be read or lack a data file
    (damage) are counted apart and named; a partial store gets the command that resumes it.
    The store's product (``product_of_store``) adds its own lines, or writes the whole report.

    Raises
    ------
    ConfigError
        ``store`` is missing or not a sweep store.
    """
    info = inspect_store(store)
    if info.kind != "sweep":
        what = "does not exist" if info.kind == "absent" else "is not a sweep store"
        raise ConfigError(f"store {str(store)!r} {what}; give the path of a `sweep run` store")
    product = product_of_store(info.attrs)
    if product.summary is not None:  # a product whose store reads otherwise (`sweep compare`)
        return product.summary(store)
    g = open_group(store)
    coords = {d: np.asarray(g[d][...]) for d in info.dims}
    grid = Grid(coords, info.chunks)
    done_raw, bad_done = read_chunks(g[DONE], grid, 0)
    have = set(info.variables)
    verdict = product.verdict if product.verdict in have else "success"
    success, bad_success = read_chunks(g[verdict], grid, 0)
    status, bad_status = (None, []) if "status" not in have else read_chunks(g["status"], grid, 0)
    unreadable = sorted(set(bad_done) | set(bad_success) | set(bad_status))
    for c in unreadable:  # their points enter no fraction
        done_raw[grid.region(c)] = 0
    names = list(verified_variables(info.attrs, sorted(info.variables))[0])
    missing = quick_check(store, grid, done_raw, names)
    for c in missing:
        done_raw[grid.region(c)] = 0
    done = done_raw == 1
    a = info.attrs
    n_done = int(done.sum())
    lines = [
        f"store            {store}",
        f"config_sha256    {a.get('config_sha256')}",
        f"model            {a.get('model_form', a.get('model'))}, {a.get('magnets')} magnets",
        f"control law      {a.get('control_law')} (target pendulum {a.get('target')})",
        f"integrator       {a.get('integrator')}, dt = {a.get('dt')} s, t_end = "
        f"{a.get('t_end')} s, {a.get('precision')}",
        *environment_lines(a),
        "grid             "
        + " x ".join(f"{d} {n}" for d, n in zip(grid.dims, grid.shape, strict=True))
        + f", chunks {grid.chunks}",
        f"points           {n_done:,} / {grid.size:,} done ({100 * n_done / grid.size:.1f} %)",
        f"chunks           {int(chunks_done(done.astype(np.uint8), grid).sum())} / "
        f"{grid.n_chunks} done",
    ]
    if unreadable or missing:
        damaged = sorted(set(unreadable) | set(missing))
        shown = ", ".join(str(c) for c in damaged[:10]) + (" ..." if len(damaged) > 10 else "")
        lines.append(
            f"damaged          {len(damaged)} chunks ({shown}) cannot be read or lack chunk "
            f"files and are not counted; `sweep status --verify {store}` checks every chunk, "
            f"`sweep repair {store}` recomputes them"
        )
    if n_done < grid.size:
        lines.append(f"resume with      {resume_command(a, store)}")
    for key in ("uncertainty", "realism"):
        if key in a:
            lines.append(f"{key:<16} {a[key]}")
    if n_done and product.success_line is not None:
        lines.append(product.success_line(success[done], a))
    elif n_done:
        frac = success[done].mean()
        lines.append(f"success          {100 * frac:.1f} % of done points")
    if n_done and status is not None:
        meanings = str(g["status"].attrs.get("flag_meanings", "")).split()
        counts = np.bincount(status[done].reshape(-1), minlength=len(meanings))
        parts = [
            f"{meanings[i] if i < len(meanings) else i} {100 * c / counts.sum():.1f} %"
            for i, c in enumerate(counts)
            if c
        ]
        lines.append("status           " + ", ".join(parts))
    if product.status is not None:
        lines.extend(product.status(g, grid, done))
    if n_done:
        gains = gain_dims(a, grid)

        def read(name: str):
            return read_chunks(g[name], grid, g[name].fill_value)[0] if name in have else None

        why, *by_setting = reason_lines(grid, done, a, gains, read)
        lines += [why, ""]
        samples = int(a.get("samples", 1)) if verdict == "success_prob" else None
        lines.extend(
            gain_table(grid, done, success, verdict, gains, coords_attrs(g, grid), samples)
        )
        lines += [*by_setting, ""]  # why the rest failed, after the success table it explains
        lines.extend(_metric_table(g, grid, names, done))
    else:
        lines.append("success          - (no point done yet)")
    for section in STATUS_SECTIONS.values():
        extra = section(g, grid)
        if extra:
            lines += ["", *extra]
    return "\n".join(lines) + "\n"


def product_of_store(attrs: Mapping[str, Any]) -> Product:
    """The product a store holds: the one its ``product`` attribute names, else the one its
    own config makes (``product_for``; stores of every version say one or the other), else
    the nominal sweep."""
    name = attrs.get("product")
    if name:
        return product_for(None, name)
    try:
        cfg = config_from_dict(tomllib.loads(attrs.get("config", "")))
    except (ConfigError, tomllib.TOMLDecodeError):
        return SWEEP
    return product_for(cfg)


def coords_attrs(g, grid: Grid) -> dict[str, dict[str, Any]]:
    """{dimension: attributes} of the grid's coordinate arrays in a store's group."""
    return {d: dict(g[d].attrs) for d in grid.dims}


def gain_dims(attrs: Mapping[str, Any], grid: Grid) -> tuple[str, ...]:
    """The dimensions of the store's law's gains (from its record; a law this process has
    not registered: every dimension beyond the initial state), at most two, for the rows and
    the columns of the gain table: of more than two, those that take several values first."""
    law = K.LAWS.get(str(attrs.get("control_law")))
    if law is not None:
        gains = law_dims(law)
    else:
        gains = tuple(d for d in grid.dims if d not in INITIAL_DIMS)
    gains = tuple(d for d in gains if d in grid.dims)
    if len(gains) > 2:
        swept = [d for d in gains if len(grid.coords[d]) > 1]
        gains = (*swept, *(d for d in gains if d not in swept))
    return gains[:2]


def _metric_table(g, grid: Grid, names: list[str], done: np.ndarray) -> list[str]:
    """One line per metric variable of the store, over its done points, read from the
    variable's own CF attributes: flags as shares of their meanings, numbers as mean, min and
    max; a declared _FillValue (or NaN) counts as missing."""
    out = ["metrics over done points (missing: no value, e.g. never reached):"]
    width = max([14, *(len(n) for n in names)])
    for name in names:
        arr = g[name]
        attrs = dict(arr.attrs)
        values = read_chunks(arr, grid, arr.fill_value)[0][done]
        fill = attrs.get("_FillValue")
        missing = np.isnan(values) if values.dtype.kind == "f" else np.zeros(values.shape, bool)
        if fill is not None and values.dtype.kind in "iu":
            missing |= values == int(fill)
        have = values[~missing]
        units = attrs.get("units", "")
        units = "" if units == "1" else f" {units}"
        if not have.size:
            text = "-"
        elif "flag_values" in attrs:
            meanings = str(attrs.get("flag_meanings", "")).split()
            flags = [int(v) for v in attrs["flag_values"]]
            text = ", ".join(
                f"{meanings[i] if i < len(meanings) else f} {100 * np.mean(have == f):.1f} %"
                for i, f in enumerate(flags)
                if np.any(have == f)
            )
        else:
            have = have.astype(np.float64)
            text = f"mean {have.mean():.4g}, min {have.min():.4g}, max {have.max():.4g}{units}"
        share = f"{100 * have.size / values.size:5.1f} % have a value" if missing.any() else ""
        out.append(f"  {name:<{width}} {text}" + (f"  ({share.strip()})" if share else ""))
    return out


def resume_command(attrs: dict, store: str | Path) -> str:
    """The command that completes a store: the recorded `sweep run` command with -o, and
    `sweep repair STORE`, which uses the store's own config."""
    repair = shlex.join(["sweep", "repair", str(store)])
    recorded = attrs.get("run_command")
    if recorded:
        return f"{recorded} -o {shlex.quote(str(store))}  (or: {repair})"
    return repair


def gain_table(
    grid: Grid,
    done: np.ndarray,
    success: np.ndarray,
    name: str,
    gains: tuple[str, ...],
    attrs: Mapping[str, Mapping[str, Any]] | None = None,
    samples: int | None = None,
) -> list[str]:
    """Success (%) of done points by the gains: rows the first of ``gains``, columns the
    second (``success``: the 0/1 labels, or the success probabilities of an uncertain sweep,
    averaged); nothing for a law without gains. ``samples`` (an uncertain sweep's rigs per
    point): each cell also gives the pooled 95 % Wilson interval of its n points x samples
    rigs."""
    if not gains:
        return []
    attrs = attrs or {}
    axes = tuple(i for i, d in enumerate(grid.dims) if d not in gains)
    n = done.sum(axis=axes)
    s = np.where(done, success, 0).sum(axis=axes)
    if len(gains) == 1:  # one column
        n, s = n[:, None], s[:, None]
    rows = grid.coords[gains[0]]
    cols = grid.coords[gains[1]] if len(gains) > 1 else np.array([np.nan])
    units = attrs.get(gains[0], {}).get("units")
    row_name = f"{gains[0]} ({units})" if units and units != "1" else gains[0]
    width = 9 if samples is None else 22
    if len(gains) > 1:
        head = f"{row_name} \\ {gains[1]}".ljust(14) + "".join(f"{e:>{width}.4g}" for e in cols)
    else:
        head = row_name.ljust(14) + f"{'':>{width}}"
    what = "mean %" if name != "success" else "%"
    interval = ""
    if samples is not None:
        interval = f" [95 % Wilson interval, pooled over the cell's points x {samples} rigs]"
    out = [f"{name} by ({', '.join(gains)}), {what} of done points{interval}:", head]

    def cell(r: int, c: int) -> str:
        if not n[r, c]:
            return f"{'-':>{width}}"
        p = s[r, c] / n[r, c]
        if samples is None:
            return f"{100 * p:>{width}.1f}"
        rigs = int(n[r, c]) * samples
        lo, hi = wilson(round(p * rigs), rigs)
        return f"{f'{100 * p:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]':>{width}}"

    for r, g0 in enumerate(rows):
        cells = [cell(r, c) for c in range(len(cols))]
        out.append(f"{g0:<14.4g}" + "".join(cells))
    return out
