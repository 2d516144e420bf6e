"""Multi-fidelity sweeps (``model.kind = "multifidelity"``): the averaged model everywhere, the
full model (6)-(7) only where the averaged verdict is not trusted.

Two passes over one store (the same `sweep run`, resumable, one fingerprint), every write a
fenced, checksummed chunk commit under the run's epoch (``sweep.store.fencing``):

1. *Averaged pass*: one chunk task per chunk, as any sweep, with the averaged model; it
   commits every metric variable and ``success_averaged`` (renamed last) and leaves
   ``decided_by`` and ``done`` unwritten: the chunk is *staged* (``sweep.store.integrity``).
2. *Full pass* (on the client, once every chunk's averaged pass is proven): the untrusted
   points, packed into dense batches wherever they lie on the grid (``sweep.engine.points``: one
   task per batch of up to ``multifidelity.batch_points`` points, padded with dead lanes,
   retried like chunks), integrated with the full model. Their results are committed chunk
   by chunk at least every ``multifidelity.checkpoint_s`` seconds: the metric variables with
   the full values at those points and ``decided_by`` = full there (renamed last). Once the
   rule has run to its end, each chunk's final ``decided_by`` (full or averaged at every
   point) and its ``done`` block are committed (``done`` last): a chunk is done when every
   point's final value is in the store.

A kill at any moment leaves chunks whose averaged pass is proven or not, full-model points
committed or not, chunks final or not; the resume verifies the store, computes the averaged
pass of the chunks it does not prove, and the full pass takes the committed full-model
points as known and computes the others.

The rule (which points are untrusted; why, from the default grid's measurements:
benchmarks/RESULTS.md, "Multi-fidelity"): the averaged model's errors sit where its map has a
boundary, but not only on its boundary cells: the full model's boundary is displaced by
several cells in some regions (large gains), and margins to the thresholds s_reach, s_hold
catch few of the errors. So:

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

import kernels as K

from ..config import MULTIFIDELITY, Config
from ..engine.execute import ChunksFailed
from ..engine.products import Product, register_product
from ..engine.records import Records, unpack
from ..store import (
    DONE,
    Grid,
    Layout,
    check_region,
    open_group,
    quiet_zarr,
    write_chunk,
    write_chunk_fenced,
)
from .basins import axes_of, boundary_mask, dilate, periodic_dims

#: variables a multi-fidelity store holds besides the metrics: (dtype, CF attributes, fill
#: value declared as _FillValue: 255 reads as missing, "not computed yet")
MULTIFIDELITY_VARIABLES: dict[str, tuple[str, dict[str, Any], Any]] = {
    "success_averaged": (
        "uint8",
        {
            "units": "1",
            "long_name": "success of the averaged model (the multi-fidelity sweep's first pass)",
            "flag_values": [0, 1],
            "flag_meanings": "false true",
        },
        255,
    ),
    "decided_by": (
        "uint8",
        {
            "units": "1",
            "long_name": "decided by the full model (1) or the averaged one (0), whose verdict "
            "and metrics the point holds (missing: undecided)",
            "flag_values": [0, 1],
            "flag_meanings": "averaged full",
        },
        255,
    ),
}


#: decided_by flag values (MULTIFIDELITY_VARIABLES) and the fill of an undecided point
AVERAGED, FULL, UNSET = 0, 1, 255

# -- the averaged pass ------------------------------------------------------------------------


def task(
    store: str, cfg: Config, grid: Grid, chunk: int, records: bytes, epoch: str
) -> dict[str, Any]:
    """task(store, cfg, grid, chunk, records, epoch) -> summary: the averaged pass of one
    chunk (runs on a worker; the same summary as ``tasks.compute_chunk``).

    Commits every metric variable of the chunk's block with the averaged model's values and
    ``success_averaged`` (renamed last), fenced by ``epoch``; ``done`` and ``decided_by``
    stay unwritten (the full pass completes the chunk).
    """
    from ..engine.batch import evaluate_points  # JAX: loaded on the worker, never in the client

    t0 = time.perf_counter()
    recs = unpack(records)
    acfg = cfg.with_model(cfg.model.kinds[0])  # the screen
    points = grid.points(chunk)
    metrics = evaluate_points(
        acfg, points, pad_to=grid.capacity, records=recs, early_exit=cfg.integrator.early_exit
    )
    t1 = time.perf_counter()
    sa = np.asarray(metrics["success"]).astype(np.uint8)
    write_chunk(
        store, grid, chunk, metrics, epoch, recs.metrics, extra={"success_averaged": sa},
        done=False,
    )  # fmt: skip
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
        seed = mf.seed_dims if mf.seed_dims is not None else default
        flood = mf.flood_dims if mf.flood_dims is not None else seed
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
    commits : int
        Chunk commits into the store (checkpoints and the final ``decided_by``/``done``).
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
    commits: int = 0
    rounds: list[int] = field(default_factory=list)

    def line(self) -> str:
        """One line for `sweep run`."""
        n = max(self.grid_size, 1)
        return (
            f"multi-fidelity: {self.untrusted:,} points ({100 * self.untrusted / n:.1f} %) "
            f"decided by the full model ({self.seeds:,} averaged boundary cells, "
            f"{self.untrusted - self.seeds:,} by the flood; {self.disagree:,} verdicts changed), "
            f"{self.computed:,} computed now in {self.batches} batches, {self.wall_s:.1f} s "
            f"({self.commits} chunk commits, {self.writes_s:.1f} s)"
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


class _Commits:
    """The full pass's results on their way into the store: buffered on the client, committed
    chunk by chunk (``flush``), each commit fenced by the run's epoch."""

    def __init__(self, store: Path, grid: Grid, records: Records, epoch: str, decided):
        self.store, self.grid, self.records, self.epoch = store, grid, records, epoch
        self.decided = decided  # the store's decided_by, kept up to date by the commits
        self.idx: list[np.ndarray] = []
        self.values: list[dict[str, np.ndarray]] = []
        self.seconds = 0.0
        self.commits = 0

    def add(self, idx: np.ndarray, metrics: dict[str, np.ndarray]) -> None:
        self.idx.append(np.asarray(idx))
        self.values.append(metrics)

    def flush(self) -> None:
        """Commit every buffered result: per touched chunk, its metric blocks with the full
        values at those points and ``decided_by`` = full there (renamed last)."""
        if not self.idx:
            return
        t = time.perf_counter()
        idx = np.concatenate(self.idx)
        vals = {k: np.concatenate([v[k] for v in self.values]) for k in self.values[0]}
        g = open_group(self.store)
        grid = self.grid
        for chunk, region, local, sel in _flat_to_chunks(grid, idx):
            blocks: dict[str, np.ndarray] = {}
            with quiet_zarr():
                for m in self.records.metrics:
                    block = np.array(g[m.name][region])
                    block[local] = np.asarray(vals[m.name][sel]).astype(m.dtype)
                    blocks[m.name] = block
                decided = np.array(self.decided[region], dtype=np.uint8)
                decided[local] = FULL
                blocks["decided_by"] = decided
                write_chunk_fenced(
                    self.store, grid.block_index(chunk), region, blocks, self.epoch,
                    last="decided_by", check=check_region,
                )  # fmt: skip
            self.decided[region] = decided
            self.commits += 1
        self.idx.clear()
        self.values.clear()
        self.seconds += time.perf_counter() - t


def _read(g, name: str, grid: Grid, fill) -> np.ndarray:
    """A whole variable; chunks that cannot be read (damage) as ``fill``."""
    from ..store import read_chunks

    return read_chunks(g[name], grid, fill)[0]


def full_pass(
    client, cfg: Config, grid: Grid, store, records: Records, epoch: str, quiet: bool
) -> FullPass:
    """full_pass(client, cfg, grid, store, records, epoch, quiet) -> FullPass: run the rule
    and the full model on the untrusted points (every chunk's averaged pass is proven), and
    commit the results and the final ``decided_by`` and ``done`` under ``epoch``.

    Full-model points already in the store (``decided_by`` = full: an interrupted run) are
    not computed again; their verdicts enter the rule as if they had just been computed.

    Raises
    ------
    ChunksFailed
        Batches kept failing after their retries; every result that came back is committed.
    Interrupted, KeyboardInterrupt
        The results that came back are committed first.
    """
    from tqdm.auto import tqdm

    from ..engine.interrupts import ignoring_signals
    from ..engine.points import Batcher

    t0 = time.perf_counter()
    store = Path(store)
    g = open_group(store)
    averaged = _read(g, "success_averaged", grid, UNSET)
    if np.any(averaged == UNSET):
        bad = [c for c, r in grid.iter_regions() if np.any(averaged[r] == UNSET)]
        raise RuntimeError(
            f"the averaged pass is not complete in chunks {bad[:10]}; run `sweep repair {store}`"
        )
    decided = _read(g, "decided_by", grid, UNSET)
    done = _read(g, DONE, grid, 0)
    known = decided == FULL
    full = np.where(known, _read(g, "success", grid, 0), UNSET).astype(np.uint8)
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

    fcfg = cfg.with_model(cfg.model.kinds[-1])  # the model that decides
    mf = cfg.multifidelity
    batch = mf.batch_points or grid.capacity
    every = mf.checkpoint_s
    batcher = Batcher(client, fcfg, records, batch, label="sweep run: full model")
    workers = batcher.workers
    commits = _Commits(store, grid, records, epoch, decided)
    last_commit = time.perf_counter()
    if len(pending):
        _log(
            f"sweep run: full model on {len(pending):,} untrusted points "
            f"({int(known.sum()):,} already in the store)"
        )
    bar = tqdm(
        total=len(pending), unit="pt", unit_scale=True, desc="full model", disable=quiet,
        dynamic_ncols=True, file=sys.stderr,
    )  # fmt: skip

    def submit(idx: np.ndarray) -> None:
        coords = np.unravel_index(idx, grid.shape)
        points = {d: grid.coords[d][c] for d, c in zip(grid.dims, coords, strict=True)}
        report.batches += batcher.submit(points, idx)
        report.rounds.append(len(idx))

    try:
        if len(pending):
            submit(pending)
        queued: list[np.ndarray] = []
        for idx, metrics in batcher.results():
            succ = np.asarray(metrics["success"]).astype(np.uint8)
            full.flat[idx] = succ
            known.flat[idx] = True
            report.computed += len(idx)
            report.steps += int(np.rint(np.asarray(metrics["t_stop"]) / fcfg.model_dt).sum())
            commits.add(idx, metrics)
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
            if time.perf_counter() - last_commit >= every:
                commits.flush()
                last_commit = time.perf_counter()
        if queued and not batcher.failed:  # submitted once fewer batches than workers run
            raise RuntimeError("the full pass ended with untrusted points not submitted")
    except KeyboardInterrupt:
        with ignoring_signals():  # keep what came back: a resume does not compute it again
            commits.flush()
        raise
    finally:
        bar.close()
    commits.flush()
    if batcher.failed:
        lost = sum(batcher.failed_points.values())
        causes = "; ".join(f"batch {b}: {why}" for b, why in sorted(batcher.failed.items())[:3])
        raise ChunksFailed(
            None,
            cfg.run.retries + 1,
            f"{len(batcher.failed)} full-model batches ({lost:,} points) failed "
            f"{cfg.run.retries + 1} times ({causes}); the averaged pass and "
            f"{int(known.sum()):,} full-model points are saved; run the same command to "
            "compute the rest",
        )
    # every point decided: the final decided_by and done, chunk by chunk (done last)
    t = time.perf_counter()
    final = np.where(untrusted | known, FULL, AVERAGED).astype(np.uint8)
    for chunk, region in grid.iter_regions():
        if np.all(done[region] == 1) and np.array_equal(commits.decided[region], final[region]):
            continue  # already final (a resumed run)
        with quiet_zarr():
            write_chunk_fenced(
                store, grid.block_index(chunk), region,
                {"decided_by": final[region], DONE: np.ones(final[region].shape, np.uint8)},
                epoch, last=DONE, check=check_region,
            )  # fmt: skip
        commits.commits += 1
    report.writes_s = commits.seconds + time.perf_counter() - t
    report.commits = commits.commits
    report.untrusted = int(final.sum())
    report.disagree = int(np.count_nonzero((final == FULL) & (full != averaged)))
    report.wall_s = time.perf_counter() - t0
    return report


def _log(msg: str) -> None:
    print(msg, file=sys.stdout, flush=True)


# -- status -------------------------------------------------------------------------------------


def status_lines(g, grid: Grid, done: np.ndarray) -> list[str]:
    """The multi-fidelity lines of `sweep status`: progress of each pass and how often the
    full model changed the averaged verdict."""
    averaged = _read(g, "success_averaged", grid, UNSET)
    decided = _read(g, "decided_by", grid, UNSET)
    success = _read(g, "success", grid, 0)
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
    if n_avg and not bool(np.all(done)):
        lines.append("                 (the full pass is not finished: run `sweep run` again)")
    return lines


def saved_line(store: Path, grid: Grid) -> str:
    """The line of an interrupted multi-fidelity run: what each pass has saved."""
    try:
        g = open_group(store)
        averaged = _read(g, "success_averaged", grid, UNSET)
        n_avg = sum(bool(np.all(averaged[r] != UNSET)) for _, r in grid.iter_regions())
        n_full = int(np.count_nonzero(_read(g, "decided_by", grid, UNSET) == FULL))
        done = _read(g, DONE, grid, 0)
        n_done = sum(bool(np.all(done[r] == 1)) for _, r in grid.iter_regions())
    except Exception:
        n_avg = n_full = n_done = 0
    return (
        f"interrupted: averaged pass {n_avg} of {grid.n_chunks} chunks saved, {n_full:,} "
        f"full-model points saved, {n_done} of {grid.n_chunks} chunks final; run the same "
        "command to resume"
    )


def layout(cfg: Config, records: Records) -> Layout:
    """The layout of a multi-fidelity store: the metric records, then the variables of
    MULTIFIDELITY_VARIABLES with ``decided_by`` completed by the full pass."""
    screen, decider = (K.MODELS[f] for f in cfg.model.forms)
    attrs = {
        "model_form": f"multifidelity: {screen.label} where trusted, {decider.label} elsewhere",
        "dt": cfg.integrator.dt,
        "averaged_dt": cfg.integrator.averaged_dt,
    }
    return Layout(records.metrics, dict(MULTIFIDELITY_VARIABLES), attrs, later="decided_by")


#: `sweep run` of model.kind = "multifidelity"
PRODUCT = register_product(
    Product(
        "multifidelity",
        "sweep run",
        task,
        layout,
        claims=lambda cfg: cfg.model.kind == MULTIFIDELITY,
        later=full_pass,
        saved=saved_line,
        status=status_lines,
    )
)

__all__ = [
    "AVERAGED",
    "FULL",
    "MULTIFIDELITY_VARIABLES",
    "PRODUCT",
    "FullPass",
    "Rule",
    "full_pass",
    "layout",
    "status_lines",
    "task",
]
