"""Basin stability by sampling (a config with [sampling]): at every grid point (the gains and
the other axes) the ``sampling.n`` initial states of ``SamplingSection.states`` are
integrated, as bSTAB and pyBasin estimate a basin's share.

The store keeps every metric per state and the sampled states themselves (``sample_E0``,
...) on a trailing ``sample`` dimension, and per grid point ``success_prob`` (the share of
the states that localize), its 95 % Wilson interval ``success_lo``, ``success_hi`` and
bSTAB's standard error ``success_se`` = sqrt(p (1 - p) / n). With [uncertainty] every
state is integrated for ``uncertainty.samples`` rigs and the share, its interval and its
error are over all n x samples trajectories (one interval over both). A sampled dimension
keeps its one grid value as a coordinate (the [simulate] or grid value, unused).
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import replace

import numpy as np

from ..config import Config
from ..engine.lanes import AGGREGATES, wilson
from ..engine.products import Product, register_product
from ..engine.records import Records, unpack
from ..store import SAMPLE, Grid, Layout, StoreVar, write_chunk

NAME = "sampled"

_NAN = float("nan")

#: the most sampled states of one grid point integrated in one batch (a batch's lanes never
#: interact: the values do not depend on it)
BATCH_LANES = 4096

PER_STATE = {"coordinates_note": "one value per sampled initial state (dimension sample)"}

#: the share of the sampled trajectories that localize, with its Wilson interval
SHARES = tuple(
    replace(v, long_name=v.long_name.replace("the sampled rigs", "the sampled trajectories"))
    for v in AGGREGATES[:3]
)

#: the standard error of the sampled share (bSTAB's)
SE = StoreVar(
    "success_se", "float64", _NAN, "1",
    "standard error of success_prob, sqrt(p (1 - p) / n) over the n sampled trajectories "
    "(bSTAB's)",
    {"valid_range": [0.0, 0.5]},
)  # fmt: skip


def _state_var(name: str) -> StoreVar:
    from ..config import dim_attrs

    units, long_name = dim_attrs()[name]
    return StoreVar(
        f"sample_{name}", "float64", _NAN, units, f"sampled {long_name}",
        dict(PER_STATE), sample=True,
    )  # fmt: skip


def layout(cfg: Config, records: Records) -> Layout:
    """The layout of a sampled sweep: success_prob, success_lo, success_hi, success_se per
    grid point, then each metric (the uncertain sweep's success_prob with [uncertainty]) and
    each sampled state per sample."""
    s = cfg.sampling
    unc = cfg.uncertainty is not None
    per_metric = (AGGREGATES[0],) if unc else tuple(records.metrics)
    kept = tuple(
        StoreVar(m.name + ("_per_state" if unc else ""), m.dtype, m.fill_value, m.units,
                 m.long_name, dict(PER_STATE), m.declare_fill, m.flags, sample=True)
        for m in per_metric
    )  # fmt: skip
    states = tuple(_state_var(d) for d in s.dims)
    per_sample = [v.name for v in (*kept, *states)]
    attrs = {
        "product": NAME,
        "sampling": s.describe(),
        "sampling_kind": s.kind,
        "sampling_dims": " ".join(s.dims),  # their one grid value is no state of the sweep
        "sampling_region": s.region_text(),
        "sampling_seed": str(s.seed),
        "samples": s.n * (cfg.uncertainty.samples if cfg.uncertainty is not None else 1),
    }
    if s.kind == "sobol":
        attrs["sampling_scramble_seed"] = str(s.seed)
    sample_attrs = {"units": "1", "long_name": "index of the sampled initial state"}
    return Layout(
        (*SHARES, SE, *kept, *states),
        attrs=attrs,
        trailing={SAMPLE: (s.n, sample_attrs)},
        trailing_of={v: (SAMPLE,) for v in per_sample},
    )


def shares(success: np.ndarray, trajectories: int) -> dict[str, np.ndarray]:
    """{success_prob, success_lo, success_hi, success_se} of per-state shares ``success``
    (B, n) (0/1, or each state's share over its rigs), ``trajectories`` per grid point."""
    p = success.mean(axis=-1)
    k = np.rint(p * trajectories)
    lo, hi = wilson(k, trajectories)
    se = np.sqrt(p * (1.0 - p) / trajectories)
    return {"success_prob": p, "success_lo": lo, "success_hi": hi, "success_se": se}


def compute_sampled_chunk(
    store: str, cfg: Config, grid: Grid, chunk: int, records: bytes, epoch: str
) -> dict:
    """The chunk task: for each grid point of the chunk, the n sampled states in batches of
    BATCH_LANES lanes (the last one padded: one compiled shape); commits the chunk's
    block (``sweep.store.write_chunk``)."""
    from ..engine.batch import evaluate_points  # JAX: on the worker
    from ..engine.lanes import draw_index

    t0 = time.perf_counter()
    recs = unpack(records)
    lay = layout(cfg, recs)
    s = cfg.sampling
    states = s.states()
    points = grid.points(chunk)
    index = draw_index(grid, chunk)
    B = len(index)
    unc = cfg.uncertainty is not None
    per = {v.name: [] for v in lay.metrics if getattr(v, "sample", False)}
    steps = 0
    width = min(s.n, BATCH_LANES)  # every batch one shape
    for i in range(B):
        pts = {k: np.repeat(v[i : i + 1], s.n) for k, v in points.items()}
        pts.update(states)
        key = (np.uint64(index[i]) * np.uint64(s.n) + np.arange(s.n, dtype=np.uint64)) % 2**32
        parts = []
        for lo in range(0, s.n, width):
            part = slice(lo, min(lo + width, s.n))
            parts.append(evaluate_points(
                cfg, {k: v[part] for k, v in pts.items()}, pad_to=width, records=recs,
                index=key[part].astype(np.uint32), early_exit=cfg.integrator.early_exit,
            ))  # fmt: skip
        out = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]}
        steps += int(np.rint(np.asarray(out["t_stop"], np.float64) / cfg.model_dt).sum())
        for name in per:
            if name.startswith("sample_"):
                per[name].append(states[name.removeprefix("sample_")])
            else:
                per[name].append(out[name.removesuffix("_per_state")])
    values = {k: np.stack(v) for k, v in per.items()}
    verdict = values["success_prob_per_state"] if unc else (values["success"] == 1)
    n_traj = s.n * (cfg.uncertainty.samples if unc else 1)
    values.update(shares(np.asarray(verdict, np.float64), n_traj))
    t1 = time.perf_counter()
    write_chunk(store, grid, chunk, values, epoch, lay.metrics)
    return {
        "chunk": chunk,
        "points": B,
        "trajectories": B * n_traj,
        "steps": steps,
        "success": int(np.rint(values["success_prob"] * n_traj).sum()),
        "compute_s": t1 - t0,
        "write_s": time.perf_counter() - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def success_line(values: np.ndarray, attrs) -> str:
    """`sweep status`: the mean sampled share over the done grid points, pooled Wilson."""
    n_done = values.size
    n = int(attrs.get("samples", 1))
    frac = float(np.mean(values))
    lo, hi = wilson(round(frac * n_done * n), n_done * n)
    se = np.sqrt(frac * (1 - frac) / (n_done * n))
    return (
        f"basin stability  {100 * frac:.1f} % mean over done grid points ({n} sampled "
        f"trajectories each; pooled 95 % Wilson interval [{100 * lo:.1f}, {100 * hi:.1f}] %, "
        f"standard error {100 * se:.2f} %)"
    )


def status(g, grid: Grid, done: np.ndarray) -> list[str]:
    """`sweep status`: each done grid point's share, interval and standard error."""
    from ..store import read_chunks

    if "success_se" not in g:
        return []
    names = ("success_prob", "success_lo", "success_hi", "success_se")
    cols = {k: read_chunks(g[k], grid, np.nan)[0] for k in names}
    swept = [d for d, n in zip(grid.dims, grid.shape, strict=True) if n > 1]
    lines = [f"sampling         {g.attrs.get('sampling', '')}", "per grid point:"]
    flat = np.flatnonzero(done.reshape(-1))
    for i in flat[:20]:
        at = np.unravel_index(i, grid.shape)
        where = ", ".join(f"{d} = {grid.coords[d][at[grid.dims.index(d)]]:g}" for d in swept)
        p, lo, hi, se = (float(cols[k].reshape(-1)[i]) for k in cols)
        lines.append(
            f"  {where or 'the point'}: {100 * p:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] "
            f"SE {100 * se:.2f} %"
        )
    if flat.size > 20:
        lines.append(f"  ... and {flat.size - 20} more")
    return lines


#: `sweep run` of a config with [sampling]
PRODUCT = register_product(
    Product(
        NAME,
        "sweep run",
        compute_sampled_chunk,
        layout,
        claims=lambda cfg: cfg.sampling is not None,
        verdict="success_prob",
        success_line=success_line,
        status=status,
    )
)
