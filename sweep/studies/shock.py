"""The minimal fatal shock (`sweep shock CONFIG`): how hard a kick a localized trajectory
survives, per grid point, as a product of the engine ("shock").

For every grid point (every sampled rig with [uncertainty]) whose own trajectory succeeds,
the chunk task kicks it at ``shock.at`` in ``shock.directions`` directions and bisects the
magnitude per direction (``sweep.studies.shock_search``: the rules). Its store holds per point
(per point and sample, on a trailing ``sample`` dimension, with [uncertainty]):

- ``shock_status``: 0 broken (some direction fails within shock.max), 1 unbroken (no
  direction fails at shock.max), 2 not successful (no search), 3 the trajectory ends before
  the kick (stopped at the energy floor or a singular boundary first, or the kick comes after
  t_end), 4 broken at min (a direction fails at shock.min already);
- ``shock_min`` (rad^2 s^-2): the minimal fatal shock, the smallest simulated failing
  magnitude over the directions (shock.min for status 4), and ``shock_survived``, the
  largest magnitude simulated to survive in that fragile direction (hi / lo within
  ``ShockSection.ratio``; 0 for status 4);
- ``shock_quantile``: the shock.quantile of the fatal magnitudes over the directions (the
  magnitude that breaks that share of them; NaN if fewer break by shock.max);
- ``shock_broken``: the share of directions broken by shock.max;
- ``shock_direction`` (its number j) and ``fragile_Wphi1``, ``fragile_v1``,
  ``fragile_Wphi2``, ``fragile_v2``: the fragile direction's unit vector in energy
  coordinates (rad/s; the fatal kick is sqrt(shock_min) times it);
- ``t_kick`` (s), ``t_reach`` (s) and ``coil_energy`` (J) of the unkicked trajectory.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ..config import Config, samples_of
from ..engine.lanes import draw_index
from ..engine.products import Product, register_product
from ..engine.records import Records, unpack
from ..store import SAMPLE, SAMPLE_ATTRS, Grid, Layout, StoreVar, write_chunk
from .shock_search import bisect, directions, evaluate_kicked, kick_steps, settings, summarize

NAME = "shock"
BROKEN, UNBROKEN, FAILED, ENDED, AT_MIN = 0, 1, 2, 3, 4
STATUS_FLAGS = (
    (0, "broken"),
    (1, "unbroken"),
    (2, "not_successful"),
    (3, "ends_before_kick"),
    (4, "broken_at_min"),
)
#: the fragile direction's components in energy coordinates
FRAGILE = ("fragile_Wphi1", "fragile_v1", "fragile_Wphi2", "fragile_v2")

_NAN = float("nan")


def variables(cfg: Config) -> tuple[StoreVar, ...]:
    """The store variables of a shock search (per sample with [uncertainty])."""
    sample = cfg.uncertainty is not None
    e = "rad2 s-2"

    def var(name, dtype, fill, units, long_name, flags=()):
        return StoreVar(name, dtype, fill, units, long_name, flags=flags, sample=sample)

    comp = ("Omega dphi1", "dv1", "Omega dphi2", "dv2")
    return (
        var("shock_status", "uint8", 255, "1", "outcome of the shock search", STATUS_FLAGS),
        var("shock_min", "float64", _NAN, e, "minimal fatal shock: kick energy (9) that breaks"
            " the hold in the most fragile direction"),
        var("shock_survived", "float64", _NAN, e, "largest kick energy simulated to survive in"
            " the fragile direction"),
        var("shock_quantile", "float64", _NAN, e, "quantile of the fatal kick energies over "
            "the directions (shock.quantile)"),
        var("shock_broken", "float64", _NAN, "1", "share of the directions broken by shock.max"),
        var("shock_direction", "int32", -1, "1", "number of the fragile direction"),
        *(var(n, "float64", _NAN, "rad s-1", f"fragile direction, {c} per unit kick energy")
          for n, c in zip(FRAGILE, comp, strict=True)),
        var("t_kick", "float64", _NAN, "s", "time of the kick"),
        var("t_reach", "float64", _NAN, "s", "t_reach of the unkicked trajectory"),
        var("coil_energy", "float64", _NAN, "J", "coil energy of the unkicked trajectory"),
    )  # fmt: skip


def layout(cfg: Config, records: Records) -> Layout:
    """layout(cfg, records) -> the shock store's Layout (per sample with [uncertainty])."""
    sh = settings(cfg)
    vs = variables(cfg)
    attrs = {
        "title": f"Minimal fatal shock ({cfg.control.law}): `sweep shock`",
        "product": NAME,
        "shock_at": str(sh.at),
        "shock_norm": sh.norm,
        "shock_max": sh.max,
        "shock_floor": sh.min,
        "shock_directions": sh.directions,
        "shock_bisections": sh.bisections,
        "shock_ratio": sh.ratio,
        "shock_seed": str(sh.seed),
        "shock_quantile": sh.quantile,
    }
    if cfg.uncertainty is None:
        return Layout(vs, attrs=attrs, program="sweep shock")
    S = samples_of(cfg)
    attrs.update(samples=S, seed=str(cfg.uncertainty.seed))
    return Layout(
        vs,
        attrs=attrs,
        program="sweep shock",
        trailing={SAMPLE: (S, dict(SAMPLE_ATTRS))},
        trailing_of={v.name: (SAMPLE,) for v in vs},
    )


def search_points(cfg: Config, points, index, records=None, pad_to=None) -> dict[str, Any]:
    """search_points(cfg, points, index, records=None, pad_to=None) -> the shock variables
    of the points ((n,) each, (n, samples) with [uncertainty]) and ``steps``, the
    trajectory-steps taken. ``pad_to``: the points' batch width (the chunk capacity), so
    every batch of a run has one shape."""
    sh = settings(cfg)
    n = len(points["E0"])
    width = (pad_to or n) * sh.directions
    pts = {k: np.asarray(v, np.float64) for k, v in points.items()}
    none = K.Kick(np.zeros(n, np.int64), np.zeros((4, n)))  # step 0: no kick, the same program
    base, steps = evaluate_kicked(cfg, (pts, np.asarray(index, np.uint32)), none, width, records)
    success = np.asarray(base["success"]).astype(bool)
    t_reach = np.asarray(base["t_reach"], np.float64)
    t_stop = np.asarray(base["t_stop"], np.float64)
    step = kick_steps(cfg, t_reach)
    dt = cfg.model_dt
    before = (step > 0) & (step <= np.rint(t_stop / dt))  # the kick meets a running state
    live = success & before
    units = directions(sh.seed, index, sh.directions, sh.norm)
    br = bisect(cfg, points, index, step, units, live=live, width=width, records=records)
    out = summarize(br, units, sh.quantile)
    at_min = out["shock_survived"] == 0
    searched = np.where(out["shock_broken"] > 0, np.where(at_min, AT_MIN, BROKEN), UNBROKEN)
    status = np.where(~success, FAILED, np.where(~before, ENDED, searched)).astype(np.uint8)
    values = {"shock_status": status}
    for k in ("shock_min", "shock_survived", "shock_quantile", "shock_broken"):
        values[k] = np.where(live, out[k], np.nan)
    values["shock_direction"] = np.where(live, out["shock_direction"], -1).astype(np.int32)
    for c, name in enumerate(FRAGILE):
        values[name] = np.where(live, out["fragile_u"][c], np.nan)
    values["t_kick"] = np.where(step > 0, step * dt, np.nan)
    values["t_reach"] = t_reach
    values["coil_energy"] = np.asarray(base["coil_energy"], np.float64)
    return {"values": values, "steps": steps + br.steps, "success": int(success.sum())}


def shock_chunk(
    store: str, cfg: Config, grid: Grid, chunk: int, records: bytes, epoch: str
) -> dict[str, Any]:
    """shock_chunk(store, cfg, grid, chunk, records, epoch) -> summary: the shock search of
    one chunk, committed under ``epoch`` (``done`` last). Runs on a worker."""
    t0 = time.perf_counter()
    recs = unpack(records)
    points = grid.points(chunk)
    found = search_points(cfg, points, draw_index(grid, chunk), recs, pad_to=grid.capacity)
    t1 = time.perf_counter()
    write_chunk(store, grid, chunk, found["values"], epoch, layout(cfg, recs).metrics)
    return {
        "chunk": chunk,
        "points": len(points["E0"]),
        "trajectories": int(np.size(found["values"]["shock_status"])),
        "steps": found["steps"],
        "success": found["success"],
        "compute_s": t1 - t0,
        "write_s": time.perf_counter() - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def summary(store: str | Path) -> str:
    """summary(store) -> the `sweep status` text of a shock store: progress, the outcomes,
    the minimal fatal shock over the broken points and its median by every dimension beyond
    the initial state (the law's gains, any extra)."""
    import xarray as xr

    ds = xr.open_zarr(store)
    done = ds["done"].values == 1
    st = ds["shock_status"].values
    m = ds["shock_min"].values
    a = ds.attrs
    lines = [
        f"store            {store}",
        f"config_sha256    {a.get('config_sha256')}",
        f"model            {a.get('model_form', a.get('model'))}, {a.get('magnets')} magnets",
        f"control law      {a.get('control_law')} (target pendulum {a.get('target')})",
        f"shock            at {a.get('shock_at')}, norm {a.get('shock_norm')}, max "
        f"{a.get('shock_max')} rad2 s-2, min {a.get('shock_floor')}, "
        f"{a.get('shock_directions')} directions, bracket ratio {a.get('shock_ratio'):.4g}",
        f"points           {int(done.sum()):,} / {done.size:,} done",
    ]
    if not done.all():
        lines.append(f"resume with      {a.get('run_command', 'sweep shock CONFIG')}")
    if st.ndim > done.ndim:  # per sample
        done = np.broadcast_to(done[..., None], st.shape)
    counts = ", ".join(f"{name} {int(np.count_nonzero(st[done] == v))}" for v, name in STATUS_FLAGS)
    lines.append(f"shock outcomes   {counts}")
    ok = done & (st == BROKEN)
    if ok.any():
        q = np.percentile(m[ok], [5, 50, 95])
        lines.append(
            f"shock_min        median {q[1]:.4g} rad2 s-2 over the broken points "
            f"(5 % {q[0]:.4g}, 95 % {q[2]:.4g})"
        )
        for dim in ds["shock_min"].dims[3 : len(ds["done"].dims)]:
            med = ds["shock_min"].where(ok).median([d for d in ds["shock_min"].dims if d != dim])
            parts = ", ".join(f"{float(c):g}: {float(v):.4g}" for c, v in zip(
                ds[dim].values, med.values, strict=True))  # fmt: skip
            lines.append(f"  by {dim:<12} median shock_min {parts}")
    return "\n".join(lines) + "\n"


def default_store(config_path: str | Path) -> Path:
    """default_store(config_path) -> outputs/<config stem>.shock.zarr."""
    return Path("outputs") / f"{Path(config_path).stem}.shock.zarr"


#: `sweep shock` as a run of the engine; its stores say so (``product`` attribute)
PRODUCT = register_product(Product(NAME, "sweep shock", shock_chunk, layout, summary=summary))


def run_shock(cfg: Config, store: str | Path, **kw):
    """run_shock(cfg, store, **kw) -> RunReport: ``sweep.engine.execute.run_sweep`` with the
    shock product (the same keywords, checks and errors)."""
    from ..engine.execute import run_sweep

    return run_sweep(cfg, store, product=PRODUCT, **kw)
