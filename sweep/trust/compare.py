"""`sweep compare CONFIG`: the full model (6)-(7) and the averaged model on the same grid, and
where averaging fails.

The paper answers "does the averaged model predict the full one?" with three trajectories
(Figs. 5, 12, 13); this answers it over whole grids. A comparison store is a sweep store of
its own layout (``store.Layout``): one chunk task integrates both models on its block and
commits it through ``sweep.store.fencing`` like any sweep chunk, so the run has the engine's
resume, verification, repair, retries, limits and interrupts (``sweep.engine.execute.run_sweep``
with ``PRODUCT``, registered as the product "compare"). Its variables:

- ``success_full``, ``success_averaged``: each model's `success`;
- ``disagree``: 1 where they differ;
- ``t_reach_full``, ``t_reach_averaged`` (s) and ``t_reach_diff`` = averaged - full (s; NaN
  unless both reach).

The store's config is the given one with ``model.kind = "full"`` (both models run whatever
kind it names). The summary splits the agreement into basin-boundary cells (a grid neighbour
along E0, P0 or Delta0 has the other full-model label) and interior cells, by E0 and by every
dimension beyond the initial state (the law's gains, any extra), and names the slices over
those dimensions and the initial-state ranges where the models disagree most.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ..config import COMPARED_KINDS, INITIAL_DIMS, Config, ConfigError
from ..engine.execute import RunReport, run_sweep
from ..engine.products import Product, register_product
from ..engine.records import Records, unpack
from ..store import Grid, Layout, write_chunk

_FLAG = {"flag_values": [0, 1], "flag_meanings": "false true"}
#: the comparison store's variables besides ``done``: (dtype, CF attributes, declared fill
#: value or None)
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
}  # fmt: skip
NAME = "compare"
#: the model kinds a comparison integrates, the reference first
KINDS = COMPARED_KINDS


def default_store(config_path: str | Path) -> Path:
    """default_store(config_path) -> outputs/<config stem>.compare.zarr."""
    return Path("outputs") / f"{Path(config_path).stem}.compare.zarr"


def compare_chunk(
    store: str, cfg: Config, grid: Grid, chunk: int, records: bytes, epoch: str
) -> dict[str, Any]:
    """compare_chunk(store, cfg, grid, chunk, records, epoch) -> summary: both models on one
    chunk, its block of the comparison store committed under ``epoch`` (``done`` last).
    Runs on a worker."""
    from ..engine.batch import evaluate_points

    t0 = time.perf_counter()
    recs = unpack(records)
    points = grid.points(chunk)
    out = {}
    steps = 0
    for kind in KINDS:
        kcfg = cfg.with_model(kind)
        m = evaluate_points(
            kcfg, points, pad_to=grid.capacity, records=recs, early_exit=cfg.integrator.early_exit
        )
        out[kind] = m
        steps += int(np.rint(np.asarray(m["t_stop"], np.float64) / kcfg.model_dt).sum())
    t1 = time.perf_counter()
    ref, other = (out[k] for k in KINDS)
    sf = np.asarray(ref["success"]).astype(np.uint8)
    sa = np.asarray(other["success"]).astype(np.uint8)
    tf = np.asarray(ref["t_reach"], np.float64)
    ta = np.asarray(other["t_reach"], np.float64)
    values = {
        "success_full": sf,
        "success_averaged": sa,
        "disagree": (sf != sa).astype(np.uint8),
        "t_reach_full": tf,
        "t_reach_averaged": ta,
        "t_reach_diff": ta - tf,
    }
    write_chunk(store, grid, chunk, {}, epoch, (), extra=values)
    return {
        "chunk": chunk,
        "points": len(sf),
        "steps": steps,
        "success": int(sf.sum()),
        "compute_s": t1 - t0,
        "write_s": time.perf_counter() - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def layout(cfg: Config, records: Records) -> Layout:
    """layout(cfg, records) -> the comparison store's Layout (no metric variables)."""
    attrs = {
        "title": f"Full vs averaged model ({cfg.control.law}): `sweep compare`",
        "product": NAME,
        "model": "full and averaged",
        "model_form": " and ".join(K.MODELS[cfg.model.form_of(k)].label for k in KINDS),
        "dt": cfg.integrator.dt,
        "averaged_dt": cfg.integrator.averaged_dt,
    }
    return Layout((), dict(VARIABLES), attrs, program="sweep compare")


#: `sweep compare` as a run of the engine; its stores say so (``product`` attribute)
PRODUCT = register_product(
    Product(NAME, "sweep compare", compare_chunk, layout, summary=lambda store: summary(store))
)


def compare_config(cfg: Config) -> Config:
    """compare_config(cfg) -> the config a comparison store holds: ``cfg`` with
    ``model.kind = "full"`` (its limits then count the full model's steps; ConfigError)."""
    return cfg if cfg.model.kind == KINDS[0] else cfg.with_model(KINDS[0])


def run_compare(
    cfg: Config,
    store: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    overwrite: bool = False,
    quiet: bool = False,
    name: str = "",
    client=None,
    yes: bool = True,
    command: str = "",
    invocation: str = "",
) -> RunReport:
    """run_compare(cfg, store, *, workers, scheduler, overwrite, quiet, name, client, yes,
    command, invocation) -> RunReport.

    Creates or resumes the comparison store and computes the chunks its data do not prove
    (``sweep.engine.execute.run_sweep`` with ``PRODUCT``: the same arguments, checks and errors).

    Raises
    ------
    ConfigError
        Nothing written: a store of another config or not a comparison store (without
        ``overwrite``), a store in use, a bad argument, a limit exceeded.
    ChunksFailed, Interrupted
        As `sweep run`.
    """
    from .annotations import require_nominal

    require_nominal(cfg, "sweep compare")
    return run_sweep(
        compare_config(cfg),
        store,
        workers=workers,
        scheduler=scheduler,
        overwrite=overwrite,
        quiet=quiet,
        name=name,
        client=client,
        yes=yes,
        command=command,
        invocation=invocation,
        product=PRODUCT,
    )


def summary(store: str | Path, limit: int = 8) -> str:
    """summary(store, limit=8) -> the comparison report: agreement overall, in boundary and
    interior cells, by E0 and every dimension beyond the initial state, the slices and ranges
    where the models disagree, and the t_reach differences.

    Raises
    ------
    ConfigError
        Not a comparison store.
    """
    from ..engine.status import resume_command
    from ..store import inspect_store, open_group, read_chunks
    from .annotations import boundary_of, by_value_table
    from .basins import percent, share

    info = inspect_store(store)
    if info.kind != "sweep" or info.attrs.get("product") != NAME:
        raise ConfigError(f"store {str(store)!r} is not a `sweep compare` store")
    g = open_group(store)
    dims = info.dims
    coords = {d: np.asarray(g[d][...]) for d in dims}
    grid = Grid(coords, info.chunks)
    read = {}
    bad: set[int] = set()
    for v, fill in (("done", 0), ("success_full", 0), ("success_averaged", 0),
                    ("t_reach_diff", np.nan)):  # fmt: skip
        read[v], unreadable = read_chunks(g[v], grid, fill)
        bad.update(unreadable)
    for c in bad:  # damaged chunks enter no share (`sweep status --verify` names them)
        read["done"][grid.region(c)] = 0
    done = read["done"] == 1
    sf = read["success_full"].astype(bool)
    sa = read["success_averaged"].astype(bool)
    dis = (sf != sa) & done
    diff = read["t_reach_diff"]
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
    if bad:
        lines.append(f"damaged          {len(bad)} chunks cannot be read and are not counted")
    if n < sf.size:
        lines.append(f"resume with      {resume_command(info.attrs, store)}")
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
        dims, coords, dis, done, boundary, ("E0", *(d for d in dims if d not in INITIAL_DIMS)),
    )  # fmt: skip
    lines.append("")
    lines += _regions(dims, coords, dis, done, limit)
    return "\n".join(lines) + "\n"


def _regions(dims, coords, dis, done, limit: int) -> list[str]:
    """The slices over the dimensions beyond the initial state (the law's gains, any extra)
    with the most disagreements, each with the range of initial states (E0, P0, Delta0)
    where they lie."""
    sliced = [d for d in dims if d not in INITIAL_DIMS]
    state = [d for d in dims if d in INITIAL_DIMS]
    order = [dims.index(d) for d in (*state, *sliced)]
    dis, done = np.transpose(dis, order), np.transpose(done, order)
    rows = []
    for index in np.ndindex(*(len(coords[d]) for d in sliced)):
        sl = (..., *index)
        d, w = dis[sl], done[sl]
        if d.any():
            values = [coords[n][i] for n, i in zip(sliced, index, strict=True)]
            rows.append((int(d.sum()), int(w.sum()), values, d))
    if not rows:
        return ["the models agree at every done point"]
    rows.sort(key=lambda r: -r[0])
    what = ", ".join(sliced) or "the whole grid"
    out = [f"where they disagree most ({what} slices; ranges of the disagreeing points):"]
    for count, total, values, d in rows[:limit]:
        idx = np.nonzero(d)
        ranges = []
        for ax, name in enumerate(state):
            vals = coords[name][idx[ax]]
            if len(coords[name]) > 1:
                ranges.append(f"{name} {vals.min():.4g}..{vals.max():.4g}")
        where = ", ".join(f"{n} = {v:.4g}" for n, v in zip(sliced, values, strict=True))
        out.append(
            f"  {where or 'all'}: {count} of {total} points "
            f"({100 * count / max(total, 1):.1f} %); " + ", ".join(ranges)
        )
    if len(rows) > limit:
        out.append(f"  ... and {len(rows) - limit} more slices with disagreements")
    return out
