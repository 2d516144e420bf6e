"""Multi-fidelity sweeps (``model.kind = "multifidelity"``): the averaged model everywhere, the
full model (6)-(7) only where the averaged verdict is not trusted.

Two passes over one store (the same `sweep run`, resumable, one fingerprint):

1. *Averaged pass*: one chunk task per chunk, as any sweep, with the averaged model; it
   writes every metric variable and ``success_averaged`` (written last: a chunk whose
   ``success_averaged`` is complete is done with this pass).
2. *Full pass*: the untrusted points, packed into dense batches wherever they lie on the grid
   (``sweep.pointwork``: one task per batch of up to ``multifidelity.batch_points`` points,
   padded with dead lanes), integrated with the full model; the client writes their metrics
   over the averaged ones and sets ``decided_by``. ``done`` becomes 1 at a point once its
   final value is in the store: at once for a full-model point, for an averaged one when the
   rule has run to its end (only then is it known that the point stays averaged).

The rule (which points are untrusted), measured on the default grid (benchmarks/RESULTS.md,
"Multi-fidelity"): the averaged model's errors sit where its map has a boundary, but not only
on its boundary cells: the full model's boundary is displaced by up to several cells in some
regions (large gains), and margins to the thresholds s_reach, s_hold (a verdict that would
change if the thresholds moved by 0.05 or 0.1) catch few of the errors. So:

- *seed*: a point is untrusted when a grid neighbour along ``seed_dims`` has the other
  averaged ``success`` label (a basin-boundary cell of the averaged map);
- *flood*: where the full model then disagrees with the averaged verdict, the point's grid
  neighbours along ``flood_dims`` are untrusted too, and so on until no new disagreement
  turns up: the full pass follows a displaced boundary as far as it goes.

Only the full model's verdicts decide the flood, and those do not depend on batch
composition: the final set of full-model points, and every value of the store, is the same
whether the pass runs in one go, is interrupted and resumed, or runs on other workers.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config
from .grid import Grid, check_region
from .labels import axes_of, boundary_mask, dilate, periodic_dims
from .records import Records, unpack
from .store import DONE, encode_metrics, open_group

#: decided_by flag values (store.MULTIFIDELITY_VARIABLES) and the fill of an undecided point
AVERAGED, FULL, UNSET = 0, 1, 255
#: seconds between two writes of the full pass's results (what a resume keeps)
CHECKPOINT_S = 60.0


# -- the averaged pass ------------------------------------------------------------------------


def task(store: str, cfg: Config, grid: Grid, chunk: int, records: bytes) -> dict[str, Any]:
    """task(store, cfg, grid, chunk, records) -> summary: the averaged pass of one chunk
    (runs on a worker; the same summary as ``tasks.compute_chunk``).

    Writes every metric variable of the chunk's block with the averaged model's values,
    then ``success_averaged``; ``done`` and ``decided_by`` stay unset.
    """
    from .batch import evaluate_points  # JAX: loaded on the worker, never in the client

    t0 = time.perf_counter()
    recs = unpack(records)
    acfg = cfg.with_model("averaged")
    points = grid.points(chunk)
    metrics = evaluate_points(
        acfg, points, pad_to=grid.capacity, records=recs, early_exit=cfg.integrator.early_exit
    )
    t1 = time.perf_counter()
    region = grid.region(chunk)
    g = open_group(store, mode="r+")
    names = [m.name for m in recs.metrics]
    for name in (*names, "success_averaged"):
        check_region(region, tuple(g[name].chunks), tuple(g[name].shape), name)
    shape = grid.chunk_shape(chunk)
    values = encode_metrics(metrics, shape, recs.metrics)
    for name in names:
        g[name][region] = values[name]
    g["success_averaged"][region] = values["success"].astype(np.uint8)
    t2 = time.perf_counter()
    steps = int(np.rint(np.asarray(metrics["t_stop"], np.float64) / acfg.model_dt).sum())
    return {
        "chunk": chunk,
        "points": len(points["E0"]),
        "steps": steps,
        "success": int(np.count_nonzero(metrics["success"])),
        "compute_s": t1 - t0,
        "write_s": t2 - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def chunks_to_average(store: str | Path, grid: Grid) -> list[int]:
    """chunks_to_average(store, grid) -> the chunks whose averaged pass is not complete
    (``success_averaged`` not written at every point)."""
    sa = np.asarray(open_group(store)["success_averaged"][...])
    return [c for c, r in grid.iter_regions() if np.any(sa[r] == UNSET)]


# -- the rule -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rule:
    """Which averaged verdicts the full model rechecks (module docstring).

    Parameters
    ----------
    seed_axes : tuple of int
        Axes whose neighbours with the other averaged label make a point untrusted.
    flood_axes : tuple of int
        Axes along which a full-model disagreement makes the neighbours untrusted.
    periodic : tuple of int
        Axes that wrap around (Delta0 over a full turn).
    """

    seed_axes: tuple[int, ...]
    flood_axes: tuple[int, ...]
    periodic: tuple[int, ...] = ()

    @classmethod
    def from_config(cls, cfg: Config, grid: Grid) -> Rule:
        """Rule.from_config(cfg, grid) -> the rule of [multifidelity] (defaults: seed and
        flood along the initial-state dimensions E0, P0, Delta0 that the grid sweeps)."""
        mf = cfg.multifidelity
        dims = grid.dims
        default = [d for d in ("E0", "P0", "Delta0") if len(grid.coords[d]) > 1]
        seed = mf.seed_dims if mf is not None and mf.seed_dims is not None else default
        flood = mf.flood_dims if mf is not None and mf.flood_dims is not None else seed
        periodic = axes_of(dims, periodic_dims(grid.coords))
        return cls(axes_of(dims, seed), axes_of(dims, flood), periodic)

    def seed(self, averaged: np.ndarray) -> np.ndarray:
        """seed(averaged) -> bool map of the untrusted averaged boundary cells."""
        return boundary_mask(averaged, self.seed_axes, self.periodic)

    def spread(self, disagree: np.ndarray, untrusted: np.ndarray) -> np.ndarray:
        """spread(disagree, untrusted) -> the points that become untrusted because of the
        disagreements ``disagree`` (their neighbours along flood_axes not yet untrusted)."""
        return dilate(disagree, self.flood_axes, self.periodic) & ~untrusted

    def closure(self, averaged: np.ndarray, full: np.ndarray) -> np.ndarray:
        """closure(averaged, full) -> the final untrusted set given every full-model label
        ``full`` (the reference the full pass reaches incrementally; for tests and
        benchmarks that know the full map)."""
        untrusted = self.seed(averaged)
        frontier = untrusted.copy()
        while frontier.any():
            new = self.spread(frontier & (full != averaged), untrusted)
            untrusted |= new
            frontier = new
        return untrusted


# -- the full pass ------------------------------------------------------------------------------


@dataclass
class FullPass:
    """What the full pass did.

    Parameters
    ----------
    seeds : int
        Untrusted points of the averaged boundary.
    untrusted : int
        Points decided by the full model in the end (seeds and flood).
    computed : int
        Full-model points integrated by this run (the others were in the store: a resume).
    disagree : int
        Untrusted points where the full verdict differs from the averaged one.
    batches : int
        Full-model tasks.
    steps : int
        Full-model trajectory-steps taken.
    wall_s : float
        Wall time of the pass, s.
    """

    seeds: int = 0
    untrusted: int = 0
    computed: int = 0
    disagree: int = 0
    batches: int = 0
    steps: int = 0
    wall_s: float = 0.0
    grid_size: int = 0
    writes_s: float = 0.0
    rounds: list[int] = field(default_factory=list)

    def line(self) -> str:
        """One line for `sweep run`."""
        n = max(self.grid_size, 1)
        return (
            f"multi-fidelity: {self.untrusted:,} points ({100 * self.untrusted / n:.1f} %) "
            f"decided by the full model ({self.seeds:,} averaged boundary cells, "
            f"{self.untrusted - self.seeds:,} by the flood; {self.disagree:,} verdicts changed), "
            f"{self.computed:,} computed now in {self.batches} batches, {self.wall_s:.1f} s "
            f"(store writes {self.writes_s:.1f} s)"
        )


def _flat_to_chunks(grid: Grid, idx: np.ndarray):
    """Group flat grid indices by chunk: yields (chunk, region, local multi-index tuple, sel)
    where ``sel`` picks the entries of ``idx`` in that chunk."""
    coords = np.unravel_index(idx, grid.shape)
    chunks = np.asarray(grid.chunks)
    block = np.stack([c // s for c, s in zip(coords, chunks, strict=True)])
    cid = np.ravel_multi_index(tuple(block), grid.blocks)
    order = np.argsort(cid, kind="stable")
    cid_sorted = cid[order]
    starts = np.flatnonzero(np.r_[True, cid_sorted[1:] != cid_sorted[:-1]])
    ends = np.r_[starts[1:], len(order)]
    for a, b in zip(starts, ends, strict=True):
        sel = order[a:b]
        c = int(cid_sorted[a])
        region = grid.region(c)
        local = tuple(coords[d][sel] - region[d].start for d in range(len(grid.shape)))
        yield c, region, local, sel


def _write_full(g, grid: Grid, idx: np.ndarray, values: dict[str, np.ndarray], records) -> None:
    """Write full-model metrics at flat indices ``idx``: the metric variables, then
    ``decided_by`` = full, then ``done`` (read-modify-write of each touched chunk)."""
    for _, region, local, sel in _flat_to_chunks(grid, idx):
        for m in records.metrics:
            arr = g[m.name]
            block = np.asarray(arr[region])
            block[local] = np.asarray(values[m.name][sel]).astype(m.dtype)
            arr[region] = block
        for name, flag in (("decided_by", FULL), (DONE, 1)):
            arr = g[name]
            block = np.asarray(arr[region])
            block[local] = flag
            arr[region] = block


def _write_final(g, grid: Grid, untrusted: np.ndarray) -> None:
    """Every point decided: ``decided_by`` (full where untrusted, else averaged), then
    ``done`` = 1, chunk by chunk."""
    for _, region in grid.iter_regions():
        g["decided_by"][region] = np.where(untrusted[region], FULL, AVERAGED).astype(np.uint8)
    for _, region in grid.iter_regions():
        g[DONE][region] = np.ones(tuple(s.stop - s.start for s in region), np.uint8)


def full_pass(client, cfg: Config, grid: Grid, store, records: Records, quiet: bool) -> FullPass:
    """full_pass(client, cfg, grid, store, records, quiet) -> FullPass: run the rule and the
    full model on the untrusted points (the averaged pass is complete), write the results.

    Full-model points already in the store (``decided_by`` = full: an interrupted run) are
    not computed again; their verdicts enter the rule as if they had just been computed.
    """
    from tqdm.auto import tqdm

    from .pointwork import Batcher

    t0 = time.perf_counter()
    g = open_group(store, mode="r+")
    averaged = np.asarray(g["success_averaged"][...])
    if np.any(averaged == UNSET):
        raise RuntimeError("the averaged pass is not complete; run `sweep run` again")
    decided = np.asarray(g["decided_by"][...])
    known = decided == FULL
    full = np.where(known, np.asarray(g["success"][...]), UNSET).astype(np.uint8)
    rule = Rule.from_config(cfg, grid)
    untrusted = rule.seed(averaged)
    report = FullPass(seeds=int(untrusted.sum()), grid_size=grid.size)
    # what the stored full verdicts already imply (a resumed pass)
    frontier = untrusted & known
    while frontier.any():
        new = rule.spread(frontier & (full != averaged), untrusted)
        untrusted |= new
        frontier = new & known
    pending = np.flatnonzero(untrusted & ~known)

    fcfg = cfg.with_model("full")
    mf = cfg.multifidelity
    batch = mf.batch_points if mf is not None and mf.batch_points else grid.capacity
    batcher = Batcher(client, fcfg, records, batch)
    workers = batcher.workers
    buffer_idx: list[np.ndarray] = []
    buffer_val: list[dict[str, np.ndarray]] = []
    last_write = time.perf_counter()
    bar = tqdm(
        total=len(pending), unit="pt", unit_scale=True, desc="full model", disable=quiet,
        dynamic_ncols=True, file=sys.stderr,
    )  # fmt: skip

    def submit(idx: np.ndarray) -> None:
        coords = np.unravel_index(idx, grid.shape)
        points = {d: grid.coords[d][c] for d, c in zip(grid.dims, coords, strict=True)}
        report.batches += batcher.submit(points, idx)
        report.rounds.append(len(idx))

    def flush() -> None:
        if buffer_idx:
            t = time.perf_counter()
            idx = np.concatenate(buffer_idx)
            vals = {k: np.concatenate([v[k] for v in buffer_val]) for k in buffer_val[0]}
            _write_full(g, grid, idx, vals, records)
            buffer_idx.clear()
            buffer_val.clear()
            report.writes_s += time.perf_counter() - t

    try:
        if len(pending):
            submit(pending)
        queued: list[np.ndarray] = []
        while batcher.in_flight:
            for idx, metrics in batcher.results():
                succ = np.asarray(metrics["success"]).astype(np.uint8)
                full.flat[idx] = succ
                known.flat[idx] = True
                report.computed += len(idx)
                report.steps += int(np.rint(np.asarray(metrics["t_stop"]) / fcfg.model_dt).sum())
                buffer_idx.append(idx)
                buffer_val.append(metrics)
                bar.update(len(idx))
                # the flood: neighbours of new disagreements (and, after a resume, of stored
                # full verdicts that the flood reaches)
                src = np.zeros(grid.shape, bool)
                src.flat[idx[succ != averaged.flat[idx]]] = True
                while src.any():
                    new = rule.spread(src, untrusted)
                    untrusted |= new
                    src = new & known & (full != averaged)
                    fresh = np.flatnonzero(new & ~known)
                    if fresh.size:
                        queued.append(fresh)
                        bar.total += fresh.size
                waiting = sum(q.size for q in queued)
                if queued and (batcher.in_flight < workers or waiting >= batch):
                    submit(np.unique(np.concatenate(queued)))
                    queued.clear()
                if time.perf_counter() - last_write > CHECKPOINT_S:
                    flush()
                    last_write = time.perf_counter()
            if queued:  # the last results left a few points: submit them
                submit(np.unique(np.concatenate(queued)))
                queued.clear()
        flush()
    finally:
        bar.close()
    t = time.perf_counter()
    _write_final(g, grid, untrusted)
    report.writes_s += time.perf_counter() - t
    report.untrusted = int(untrusted.sum())
    report.disagree = int(np.count_nonzero(untrusted & (full != averaged)))
    report.wall_s = time.perf_counter() - t0
    return report


# -- status -------------------------------------------------------------------------------------


def status_lines(g, done: np.ndarray) -> list[str]:
    """The multi-fidelity lines of `sweep status`: progress of each pass and how often the
    full model changed the averaged verdict."""
    averaged = np.asarray(g["success_averaged"][...])
    decided = np.asarray(g["decided_by"][...])
    success = np.asarray(g["success"][...])
    n = averaged.size
    n_avg = int(np.count_nonzero(averaged != UNSET))
    full = decided == FULL
    n_full = int(full.sum())
    changed = int(np.count_nonzero(full & (success != averaged)))
    lines = [
        f"averaged pass    {n_avg:,} / {n:,} points ({100 * n_avg / n:.1f} %), averaged_dt = "
        f"{g.attrs.get('averaged_dt')} s",
        f"full pass        {n_full:,} points decided by the full model "
        f"({100 * n_full / n:.1f} % of the grid); it changed the averaged verdict at "
        f"{changed:,} of them",
    ]
    if n_full and not bool(np.all(done)):
        lines.append("                 (the full pass is not finished: run `sweep run` again)")
    return lines


__all__ = [
    "AVERAGED",
    "FULL",
    "FullPass",
    "Rule",
    "chunks_to_average",
    "full_pass",
    "status_lines",
    "task",
]
