"""`sweep compare CONFIG`: the full model (6)-(7) and the averaged model on the same grid, and
where averaging fails.

The paper answers "does the averaged model predict the full one?" with three trajectories
(Figs. 5, 12, 13); this answers it over whole grids. One chunk task integrates both models on
its block and writes the comparison store (resumable like a sweep; one chunk = one task):

- ``success_full``, ``success_averaged``: each model's `success`;
- ``disagree``: 1 where they differ;
- ``t_reach_full``, ``t_reach_averaged`` (s) and ``t_reach_diff`` = averaged - full (s; NaN
  unless both reach).

The summary splits the agreement into basin-boundary cells (a grid neighbour along E0, P0 or
Delta0 has the other full-model label) and interior cells, and by E0, i0 and eta, and names
the (i0, eta) slices and initial-state ranges where the models disagree most.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config, ConfigError
from .grid import Grid, check_region
from .records import Records, unpack

_FLAG = {"flag_values": [0, 1], "flag_meanings": "false true"}
#: the comparison store's variables: (dtype, CF attributes, declared fill value or None)
VARIABLES: dict[str, tuple[str, dict[str, Any], object]] = {
    "success_full": ("uint8", {"units": "1", "long_name": "success of the full model (6)-(7)",
                               **_FLAG}, None),
    "success_averaged": ("uint8", {"units": "1", "long_name": "success of the averaged model",
                                   **_FLAG}, None),
    "disagree": ("uint8", {"units": "1", "long_name": "the two models' success differ",
                           **_FLAG}, None),
    "t_reach_full": ("float64", {"units": "s", "long_name": "t_reach of the full model"},
                     float("nan")),
    "t_reach_averaged": ("float64", {"units": "s", "long_name": "t_reach of the averaged model"},
                         float("nan")),
    "t_reach_diff": ("float64", {"units": "s", "long_name": "t_reach of the averaged model minus "
                                 "that of the full model (NaN unless both reach)"}, float("nan")),
    "done": ("uint8", {"units": "1", "long_name": "point computed", "flag_values": [0, 1],
                       "flag_meanings": "not_computed computed"}, None),
}  # fmt: skip
PRODUCT = "compare"


def default_store(config_path: str | Path) -> Path:
    """default_store(config_path) -> outputs/<config stem>.compare.zarr."""
    return Path("outputs") / f"{Path(config_path).stem}.compare.zarr"


def compare_chunk(
    store: str, cfg: Config, grid: Grid, chunk: int, records: bytes
) -> dict[str, Any]:
    """compare_chunk(store, cfg, grid, chunk, records) -> summary: both models on one chunk,
    its block of the comparison store written (``done`` last). Runs on a worker."""
    from .batch import evaluate_points
    from .store import open_group

    t0 = time.perf_counter()
    recs = unpack(records)
    points = grid.points(chunk)
    out = {}
    steps = 0
    for kind in ("full", "averaged"):
        kcfg = cfg.with_model(kind)
        m = evaluate_points(kcfg, points, pad_to=grid.capacity, records=recs)
        out[kind] = m
        steps += int(np.rint(np.asarray(m["t_stop"], np.float64) / kcfg.model_dt).sum())
    t1 = time.perf_counter()
    shape = grid.chunk_shape(chunk)
    sf = np.asarray(out["full"]["success"]).astype(np.uint8)
    sa = np.asarray(out["averaged"]["success"]).astype(np.uint8)
    tf = np.asarray(out["full"]["t_reach"], np.float64)
    ta = np.asarray(out["averaged"]["t_reach"], np.float64)
    values = {
        "success_full": sf,
        "success_averaged": sa,
        "disagree": (sf != sa).astype(np.uint8),
        "t_reach_full": tf,
        "t_reach_averaged": ta,
        "t_reach_diff": ta - tf,
        "done": np.ones(sf.shape, np.uint8),
    }
    region = grid.region(chunk)
    g = open_group(store, mode="r+")
    for name in VARIABLES:
        check_region(region, tuple(g[name].chunks), tuple(g[name].shape), name)
    for name in VARIABLES:  # done last
        g[name][region] = values[name].reshape(shape)
    return {
        "chunk": chunk,
        "points": len(sf),
        "steps": steps,
        "success": int(sf.sum()),
        "compute_s": t1 - t0,
        "write_s": time.perf_counter() - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def _create(path: Path, cfg: Config, grid: Grid, name: str) -> None:
    import dask.array as da
    import xarray as xr

    from .config import dim_attrs
    from .store import _quiet_zarr, global_attrs

    attrs = dim_attrs()
    coords = {
        d: (d, v, {"units": attrs[d][0], "long_name": attrs[d][1]}) for d, v in grid.coords.items()
    }
    data, encoding = {}, {}
    for v, (dt, at, fill) in VARIABLES.items():
        zero = fill if fill is not None else 0
        data[v] = (grid.dims, da.full(grid.shape, zero, dtype=dt, chunks=grid.chunks), dict(at))
        encoding[v] = {"chunks": grid.chunks, "_FillValue": fill}
    g_attrs = global_attrs(cfg.with_model("full"), name, ())
    g_attrs.update(
        title=f"Full vs averaged model ({cfg.control.law}): `sweep compare`",
        product=PRODUCT,
        config=cfg.to_toml(),
        config_sha256=cfg.fingerprint(),
        model="full and averaged",
        model_form=f"full (6)-(7) and averaged ({cfg.model.averaged_form})",
        averaged_dt=cfg.integrator.averaged_dt,
        metrics=[],
        history=g_attrs["history"].replace("sweep run", "sweep compare"),
    )
    ds = xr.Dataset(data, coords=coords, attrs=g_attrs)
    with _quiet_zarr():
        ds.to_zarr(str(path), mode="a", compute=False, encoding=encoding, zarr_format=3,
                   consolidated=True)  # fmt: skip


def run_compare(
    cfg: Config,
    store: str | Path,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    overwrite: bool = False,
    quiet: bool = False,
    name: str = "",
):
    """run_compare(cfg, store, *, workers, scheduler, overwrite, quiet, name) -> RunReport.

    Creates or resumes the comparison store and computes its missing chunks on Dask workers.

    Raises
    ------
    ConfigError
        Nothing written: a store of another config or not a comparison store (without
        ``overwrite``), a store in use, a bad argument.
    """
    from contextlib import ExitStack

    from .engine import RunReport, _client, _compute, _setup_workers, check_scheduler
    from .store import LOCK_NAME, StoreLock, chunks_done, clear_store, inspect_store, open_group

    t_start = time.perf_counter()
    store = Path(store)
    if workers < 1:
        raise ConfigError(f"--workers = {workers}: must be >= 1")
    scheduler = check_scheduler(scheduler)
    grid = Grid.from_config(cfg)
    fingerprint = cfg.fingerprint()
    records = Records.from_config(cfg)

    def check(info) -> bool:
        """True when the store at the path is this comparison (resume), False when it is new
        or replaced (--overwrite); ConfigError when it may not be written."""
        if info.kind in ("absent", "empty"):
            return False
        ours = (
            info.kind == "sweep"
            and info.attrs.get("product") == PRODUCT
            and info.attrs.get("config_sha256") == fingerprint
            and (info.shape, info.chunks, info.dims) == (grid.shape, grid.chunks, grid.dims)
            and set(info.variables) == set(VARIABLES)
        )
        if ours:
            return True
        if info.kind == "foreign" and not (overwrite and (store / LOCK_NAME).exists()):
            raise ConfigError(
                f"store {str(store)!r} exists and is not a sweep store; refusing to write "
                "there; choose another path with -o"
            )
        if not overwrite:
            raise ConfigError(
                f"store {str(store)!r} holds another config's or another command's results; "
                "use --overwrite to replace it or -o for another store"
            )
        return False

    check(inspect_store(store))
    with ExitStack() as stack:
        store.mkdir(parents=True, exist_ok=True)
        stack.enter_context(StoreLock(store))
        info = inspect_store(store)
        resume = check(info)
        if resume:
            done = np.asarray(open_group(store)["done"][...])
            todo = [int(c) for c in np.flatnonzero(~chunks_done(done, grid))]
        else:
            if info.kind not in ("absent", "empty"):
                clear_store(store)
            _create(store, cfg, grid, name)
            todo = list(grid.chunk_ids())
        report = RunReport(store, grid.n_chunks, grid.size, grid.n_chunks - len(todo))
        if todo:
            client = _client(scheduler, workers, stack)
            _setup_workers(client, scheduler is None)
            _compute(
                client, cfg, grid, store, todo, report, quiet, records, compare_chunk,
                "sweep compare",
            )  # fmt: skip
    report.wall_s = time.perf_counter() - t_start
    return report


def summary(store: str | Path, limit: int = 8) -> str:
    """summary(store, limit=8) -> the comparison report: agreement overall, in boundary and
    interior cells, by E0, i0 and eta, the slices and ranges where the models disagree, and
    the t_reach differences.

    Raises
    ------
    ConfigError
        Not a comparison store.
    """
    from .labels import percent, share
    from .store import inspect_store, open_group
    from .trust import boundary_of, by_value_table

    info = inspect_store(store)
    if info.kind != "sweep" or info.attrs.get("product") != PRODUCT:
        raise ConfigError(f"store {str(store)!r} is not a `sweep compare` store")
    g = open_group(store)
    dims = info.dims
    coords = {d: np.asarray(g[d][...]) for d in dims}
    done = np.asarray(g["done"][...]) == 1
    sf = np.asarray(g["success_full"][...]).astype(bool)
    sa = np.asarray(g["success_averaged"][...]).astype(bool)
    dis = (sf != sa) & done
    diff = np.asarray(g["t_reach_diff"][...])
    boundary = boundary_of(sf, dims, coords)
    n = int(done.sum())
    lines = [
        f"comparison store {store}: {n:,} / {sf.size:,} points done",
        f"success: full model {percent(share(sf, done))}, averaged model "
        f"{percent(share(sa, done))} of the points",
        f"agreement: {percent(1 - share(dis, done))} overall; "
        f"{percent(1 - share(dis, done & ~boundary))} in interior cells "
        f"({int((done & ~boundary).sum()):,} points), "
        f"{percent(1 - share(dis, done & boundary))} in boundary cells "
        f"({int((done & boundary).sum()):,} points: a neighbour along E0, P0 or Delta0 has the "
        "other full-model label)",
        f"disagreements: {int(dis.sum()):,}: full succeeds, averaged fails at "
        f"{int((dis & sf).sum()):,}; averaged succeeds, full fails at {int((dis & sa).sum()):,}",
    ]
    both = done & np.isfinite(diff)
    if both.any():
        d = diff[both]
        lines.append(
            f"t_reach (averaged - full) where both reach ({int(both.sum()):,} points): median "
            f"{np.median(d):+.3f} s, mean {d.mean():+.3f} s, 95 % of |difference| below "
            f"{np.percentile(np.abs(d), 95):.3f} s"
        )
    lines.append("")
    lines += by_value_table(
        "where averaging fails (share of points that disagree):",
        dims, coords, dis, done, boundary, ("E0", "i0", "eta"),
    )  # fmt: skip
    lines.append("")
    lines += _regions(dims, coords, dis, done, limit)
    return "\n".join(lines) + "\n"


def _regions(dims, coords, dis, done, limit: int) -> list[str]:
    """The slices over the last two dimensions with the most disagreements, each with the
    range of initial states (E0, P0, Delta0) where they lie."""
    a, b = dims[-2], dims[-1]
    rows = []
    for i, va in enumerate(coords[a]):
        for j, vb in enumerate(coords[b]):
            d, w = dis[..., i, j], done[..., i, j]
            if d.any():
                rows.append((int(d.sum()), int(w.sum()), va, vb, d))
    if not rows:
        return ["the models agree at every done point"]
    rows.sort(key=lambda r: -r[0])
    out = [f"where they disagree most ({a}, {b} slices; ranges of the disagreeing points):"]
    for count, total, va, vb, d in rows[:limit]:
        idx = np.nonzero(d)
        ranges = []
        for ax, name in enumerate(dims[:-2]):
            vals = coords[name][idx[ax]]
            if len(coords[name]) > 1:
                ranges.append(f"{name} {vals.min():.4g}..{vals.max():.4g}")
        out.append(
            f"  {a} = {va:.4g}, {b} = {vb:.4g}: {count} of {total} points "
            f"({100 * count / max(total, 1):.1f} %); " + ", ".join(ranges)
        )
    if len(rows) > limit:
        out.append(f"  ... and {len(rows) - limit} more slices with disagreements")
    return out
