"""Multi-fidelity sweeps (``model.kind = "multifidelity"``): a screen everywhere, the full
model (6)-(7) at integrator.dt only where the screen's verdict is not trusted. The screen
(``[multifidelity] screen``) is the full model at ``screen_dt`` (the coarse screen, its rule
in ``sweep.trust.screen``) or the averaged model.

Two passes over one store (the same `sweep run`, resumable, one fingerprint), every write a
fenced, checksummed chunk commit under the run's epoch (``sweep.store.fencing``):

1. *Screen pass*: one chunk task per chunk, as any sweep, with the screen; it commits every
   metric variable, the screen's own variables (the coarse screen: its margins, its verdict
   at 2 x screen_dt, ``step_certified`` unset) and its verdict ``success_screen`` or
   ``success_averaged`` (renamed last), and leaves ``decided_by`` and ``done`` unwritten: the
   chunk is *staged* (``sweep.store.integrity``).
2. *Full pass* (on the client, once every chunk's screen pass is proven): the untrusted
   points, packed into dense batches wherever they lie on the grid (``sweep.engine.points``: one
   task per batch of up to ``multifidelity.batch_points`` points, padded with dead lanes,
   retried like chunks), integrated with the full model. Their results are committed chunk
   by chunk at least every ``multifidelity.checkpoint_s`` seconds: the metric variables with
   the full values at those points and ``decided_by`` = full there (renamed last). Once the
   rule has run to its end, each chunk's final ``decided_by`` (full or screen at every
   point), ``step_certified`` (coarse screen) and its ``done`` block are committed (``done``
   last), with the chunk's last results where some are still buffered: a chunk is done when
   every point's final value is in the store.

A kill at any moment leaves chunks whose screen pass is proven or not, full-model points
committed or not, chunks final or not; the resume verifies the store, computes the screen
pass of the chunks it does not prove, and the full pass takes the committed full-model
points as known and computes the others.

The averaged screen's rule (why, from the default grid's measurements: benchmarks/RESULTS.md,
"Multi-fidelity"): the averaged model's errors sit where its map has a boundary, but not only
on its boundary cells: the full model's boundary is displaced by several cells in some regions
(large gains), and margins to the thresholds s_reach, s_hold catch few of the errors. So:

- *seed*: a point is untrusted when a grid neighbour along ``seed_dims`` has the other
  averaged ``success`` label (a basin-boundary cell of the averaged map);
- *flood*: where the full model then disagrees with the averaged verdict, the point's grid
  neighbours along ``flood_dims`` are untrusted too, and so on until no new disagreement
  turns up: the full pass follows a displaced boundary as far as it goes.

The coarse screen's seeds are its pilot, then the points its margins and step check leave
untrusted (``sweep.trust.screen``); the same flood follows.

Only the full model's verdicts decide the flood (and the coarse screen's seeds), and those do
not depend on batch composition: the final set of full-model points, and every value of the
store, is the same whether the pass runs in one go, is interrupted and resumed, or runs on
other workers.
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

from ..config import MULTIFIDELITY, MULTIFIDELITY_KINDS, Config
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
from .confirm import FULL, UNSET, Commits
from .multifidelity_status import saved_line, status_lines
from .screen import (
    MARGIN_NAMES,
    MARGIN_UNITS,
    MARGINS,
    MarginErrors,
    grid_E0,
    margins,
    pilot_mask,
    read_whole,
    screen_margins,
    stored_margins,
)


def _flag(long_name: str, no: str = "false", yes: str = "true") -> tuple[str, dict, int]:
    """A 0/1 uint8 store variable with CF flag attributes; 255 reads as missing."""
    return "uint8", K.cf_attrs("1", long_name, ((0, no), (1, yes))), UNSET


#: variables a multi-fidelity store of the averaged screen holds besides the metrics: (dtype,
#: CF attributes, fill value declared as _FillValue: 255 reads as missing, "not computed yet")
MULTIFIDELITY_VARIABLES: dict[str, tuple[str, dict[str, Any], Any]] = {
    "success_averaged": _flag(
        "success of the averaged model (the multi-fidelity sweep's first pass)"
    ),
    "decided_by": _flag(
        "decided by the full model (1) or the averaged one (0), whose verdict and metrics the "
        "point holds (missing: undecided)",
        "averaged",
        "full",
    ),
}

#: the variables of a coarse-screen store besides the metrics (the same layout rules)
COARSE_VARIABLES: dict[str, tuple[str, dict[str, Any], Any]] = {
    **{
        f"margin_{k}": (
            "float64",
            K.cf_attrs(MARGIN_UNITS[k], f"coarse screen's margin: {MARGIN_NAMES[k]}"),
            np.nan,
        )
        for k in MARGINS
    },
    "success_check": _flag("success of the coarse screen at 2 x screen_dt (its step check)"),
    "step_certified": _flag(
        "success the same at the two steps the point was computed at (the full model: "
        "screen_dt and integrator.dt; the screen: screen_dt and 2 x screen_dt); 0: unsettled, "
        "missing: computed at one step",
        "unsettled",
        "certified",
    ),
    "success_screen": _flag("success of the coarse screen (the full model at screen_dt)"),
    "decided_by": _flag(
        "decided by the full model at integrator.dt (1) or by the coarse screen (0), whose "
        "verdict and metrics the point holds (missing: undecided)",
        "screen",
        "full",
    ),
}

#: decided_by's flag of a point the screen decided (the full model's: FULL; undecided: UNSET)
AVERAGED = SCREEN = 0


def variables(cfg: Config) -> dict[str, tuple[str, dict[str, Any], Any]]:
    """The variables a multi-fidelity store of ``cfg`` holds besides the metrics."""
    if not cfg.coarse_screen:
        return dict(MULTIFIDELITY_VARIABLES)
    out = dict(COARSE_VARIABLES)
    if not cfg.multifidelity.step_check:
        out.pop("success_check")
    return out


# -- the averaged pass ------------------------------------------------------------------------


def screen_config(cfg: Config) -> Config:
    """screen_config(cfg) -> the config of the screen: the full model at screen_dt (the
    coarse screen) or the averaged model."""
    if cfg.coarse_screen:
        return cfg.with_model(MULTIFIDELITY_KINDS[-1], **{"integrator.dt": cfg.screen_dt})
    return cfg.with_model(cfg.model.kinds[0])


def screen_variable(cfg: Config) -> str:
    """The variable of the screen's own verdict ("success_screen" or "success_averaged"):
    the one its pass commits last, proof that the chunk's first pass is whole."""
    return "success_screen" if cfg.coarse_screen else "success_averaged"


def task(
    store: str, cfg: Config, grid: Grid, chunk: int, records: bytes, epoch: str
) -> dict[str, Any]:
    """task(store, cfg, grid, chunk, records, epoch) -> summary: the screen's pass of one
    chunk (runs on a worker; the same summary as ``tasks.compute_chunk``).

    Commits every metric variable of the chunk's block with the screen's values and the
    screen's own variables (the coarse screen: its margins, its verdict at 2 x screen_dt and
    ``step_certified`` unset), its verdict last, fenced by ``epoch``; ``done`` and ``decided_by``
    stay unwritten (the full pass completes the chunk).
    """
    from ..engine.batch import evaluate_points  # JAX: loaded on the worker, never in the client

    t0 = time.perf_counter()
    recs = unpack(records)
    scfg = screen_config(cfg)
    points = grid.points(chunk)
    run = dict(pad_to=grid.capacity, records=recs, early_exit=cfg.integrator.early_exit)
    metrics = evaluate_points(scfg, points, **run)
    steps = int(np.rint(np.asarray(metrics["t_stop"], np.float64) / scfg.model_dt).sum())
    extra: dict[str, np.ndarray] = {}
    if cfg.coarse_screen:
        from .screen import margins

        for k, v in margins(metrics, points["E0"], cfg).items():
            extra[f"margin_{k}"] = v
        if cfg.multifidelity.step_check:
            ccfg = cfg.with_model(MULTIFIDELITY_KINDS[-1], **{"integrator.dt": 2 * cfg.screen_dt})
            check = evaluate_points(ccfg, points, **run)
            extra["success_check"] = np.asarray(check["success"]).astype(np.uint8)
            steps += int(np.rint(np.asarray(check["t_stop"], np.float64) / ccfg.model_dt).sum())
        extra["step_certified"] = np.full(len(points["E0"]), UNSET, np.uint8)
    t1 = time.perf_counter()
    extra[screen_variable(cfg)] = np.asarray(metrics["success"]).astype(np.uint8)  # last
    write_chunk(store, grid, chunk, metrics, epoch, recs.metrics, extra=extra, done=False)
    t2 = time.perf_counter()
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
        Points the rule made untrusted before any flood (the averaged screen: its basin
        boundary; the coarse screen: the pilot, near margins, step-check flips and the points
        it cannot judge).
    untrusted : int
        Points decided by the full model in the end (seeds and flood).
    computed : int
        Full-model points integrated by this run (the others were in the store: a resume).
    disagree : int
        Untrusted points where the full verdict differs from the screen's.
    batches : int
        Full-model tasks.
    steps : int
        Full-model trajectory-steps taken.
    wall_s : float
        Wall time of the pass, s.
    commits : int
        Chunk commits into the store (checkpoints and the final ``decided_by``/``done``).
    errors : MarginErrors, optional
        The coarse screen's margin errors, measured on its pilot.
    certified, unsettled : int
        Coarse screen: points whose verdict was the same at their two steps, and those whose
        verdict changed.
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
    screen: str = "averaged"
    errors: MarginErrors | None = None
    certified: int = 0
    unsettled: int = 0

    def line(self) -> str:
        """One line for `sweep run` (two for the coarse screen: its margin errors)."""
        n = max(self.grid_size, 1)
        seeds = "averaged boundary cells" if self.screen == "averaged" else "seeds of the rule"
        out = (
            f"multi-fidelity: {self.untrusted:,} points ({100 * self.untrusted / n:.1f} %) "
            f"decided by the full model ({self.seeds:,} {seeds}, "
            f"{self.untrusted - self.seeds:,} by the flood; {self.disagree:,} verdicts changed), "
            f"{self.computed:,} computed now in {self.batches} batches, {self.wall_s:.1f} s "
            f"({self.commits} chunk commits, {self.writes_s:.1f} s)"
        )
        if self.screen == "coarse":
            out += (
                f"; {self.certified:,} points certified, {self.unsettled:,} unsettled\n"
                f"multi-fidelity: {self.errors.line() if self.errors else 'no pilot'}"
            )
        return out


class _CoarseSeeds:
    """The coarse screen's seeds: the pilot first; once every pilot point is known, the
    margin errors it measures and the points they make untrusted (sweep.trust.screen)."""

    def __init__(self, g, cfg: Config, grid: Grid, known: np.ndarray, screen: np.ndarray):
        self.cfg = cfg
        mf = cfg.multifidelity
        self.E0 = grid_E0(grid)
        self.screen_m = screen_margins(g, grid)
        self.fine_m = {k: np.full(grid.shape, np.nan) for k in MARGINS}
        if known.any():  # the stored full-model points (a resume): their margins at dt
            for k, v in stored_margins(g, grid, cfg, known).items():
                self.fine_m[k][known] = v
        self.check = read_whole(g, "success_check", grid, UNSET) if mf.step_check else None
        self.screen = screen
        self.pilot = pilot_mask(grid.shape, mf.pilot_fraction)
        self.errors: MarginErrors | None = None

    def add(self, idx: np.ndarray, metrics: dict[str, np.ndarray]) -> None:
        """The margins at dt of full-model results at flat indices ``idx``."""
        for k, v in margins(metrics, self.E0.flat[idx], self.cfg).items():
            self.fine_m[k].flat[idx] = v

    def ready(self, known: np.ndarray) -> np.ndarray | None:
        """The rule's seeds once the whole pilot is known (once; None before and after)."""
        if self.errors is not None or not known[self.pilot].all():
            return None
        p = self.pilot
        self.errors = MarginErrors.measure(
            {k: v[p] for k, v in self.screen_m.items()},
            {k: v[p] for k, v in self.fine_m.items()},
            self.cfg.multifidelity.margin_quantile,
        )
        seeds = self.errors.untrusted(self.screen_m)
        if self.check is not None:
            seeds |= self.check != self.screen
        return seeds


def full_pass(
    client, cfg: Config, grid: Grid, store, records: Records, epoch: str, quiet: bool
) -> FullPass:
    """full_pass(client, cfg, grid, store, records, epoch, quiet) -> FullPass: run the rule
    and the full model on the untrusted points (every chunk's screen pass is proven), and
    commit the results and the final ``decided_by`` (and ``step_certified``) and ``done`` under
    ``epoch``.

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
    coarse = cfg.coarse_screen
    screen = read_whole(g, screen_variable(cfg), grid, UNSET)
    if np.any(screen == UNSET):
        bad = [c for c, r in grid.iter_regions() if np.any(screen[r] == UNSET)]
        raise RuntimeError(
            f"the screen's pass is not complete in chunks {bad[:10]}; run `sweep repair {store}`"
        )
    decided = read_whole(g, "decided_by", grid, UNSET)
    done = read_whole(g, DONE, grid, 0)
    known = decided == FULL
    full = np.where(known, read_whole(g, "success", grid, 0), UNSET).astype(np.uint8)
    rule = Rule.from_config(cfg, grid)
    coarse_seeds = _CoarseSeeds(g, cfg, grid, known, screen) if coarse else None
    untrusted = coarse_seeds.pilot.copy() if coarse else rule.seed(screen)
    report = FullPass(grid_size=grid.size, screen=cfg.multifidelity.screen)
    seeded = untrusted.copy()  # the rule's seeds (the flood adds the others)
    queued: list[np.ndarray] = []

    def grow(new: np.ndarray) -> None:
        """``new`` just became untrusted: queue what is not known, and flood from the known
        points among them where the full model disagrees, until nothing new turns up."""
        nonlocal untrusted
        while new.any():
            fresh = np.flatnonzero(new & ~known)
            if fresh.size:
                queued.append(fresh)
            new = rule.spread(new & known & (full != screen), untrusted)
            untrusted |= new

    def seed_more() -> None:
        seeds = coarse_seeds.ready(known) if coarse else None
        if seeds is not None:
            seeded[...] = seeded | seeds
            new = seeds & ~untrusted
            untrusted[...] = untrusted | new
            grow(new)

    grow(untrusted.copy())  # what the stored full verdicts already imply (a resume)
    seed_more()
    pending = np.unique(np.concatenate(queued)) if queued else np.zeros(0, np.intp)
    queued.clear()

    fcfg = cfg.with_model(cfg.model.kinds[-1])  # the model that decides
    mf = cfg.multifidelity
    batch = mf.batch_points or grid.capacity
    every = mf.checkpoint_s
    # padded to the chunk capacity where the batches are that wide: the chunk programs serve
    # them (the coarse screen's, whose step is a runtime argument), no other shape compiles
    whole = batch == grid.capacity and cfg.integrator.early_exit
    batcher = Batcher(client, fcfg, records, batch, label="sweep run: full model", whole=whole)
    workers = batcher.workers
    commits = Commits(store, grid, records, epoch, decided)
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
        for idx, metrics in batcher.results():
            succ = np.asarray(metrics["success"]).astype(np.uint8)
            full.flat[idx] = succ
            known.flat[idx] = True
            report.computed += len(idx)
            report.steps += int(np.rint(np.asarray(metrics["t_stop"]) / fcfg.model_dt).sum())
            commits.add(idx, metrics)
            bar.update(len(idx))
            if coarse:
                coarse_seeds.add(idx, metrics)
            # the flood: neighbours of new disagreements (and, after a resume, of stored
            # full verdicts that the flood reaches)
            src = np.zeros(grid.shape, bool)
            src.flat[idx[succ != screen.flat[idx]]] = True
            new = rule.spread(src, untrusted)
            untrusted |= new
            before = sum(q.size for q in queued)
            grow(new)
            seed_more()
            waiting = sum(q.size for q in queued)
            bar.total += waiting - before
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
    if batcher.failed:
        commits.flush()
        lost = sum(batcher.failed_points.values())
        causes = "; ".join(f"batch {b}: {why}" for b, why in sorted(batcher.failed.items())[:3])
        raise ChunksFailed(
            None,
            cfg.run.retries + 1,
            f"{len(batcher.failed)} full-model batches ({lost:,} points) failed "
            f"{cfg.run.retries + 1} times ({causes}); the screen's pass and "
            f"{int(known.sum()):,} full-model points are saved; run the same command to "
            "compute the rest",
        )
    # every point decided: the final decided_by (and step_certified) and done, chunk by
    # chunk, done last; a chunk with results still buffered gets them in the same commit
    final = np.where(untrusted | known, FULL, AVERAGED).astype(np.uint8)
    blocks = {"decided_by": final}
    if coarse:
        # the full model's points: their two steps agree or not; the screen's: checked at
        # 2 x screen_dt (a difference made the point untrusted) or at one step only
        certified = np.full(grid.shape, UNSET, np.uint8)
        if coarse_seeds.check is not None:
            certified[final != FULL] = 1
        certified[final == FULL] = (full == screen)[final == FULL]
        blocks["step_certified"] = certified
        report.certified = int(np.count_nonzero(certified == 1))
        report.unsettled = int(np.count_nonzero(certified == 0))
        report.errors = coarse_seeds.errors
        stored_cert = read_whole(g, "step_certified", grid, UNSET)

    def final_blocks(region) -> dict[str, np.ndarray]:
        values = {k: v[region] for k, v in blocks.items()}
        values[DONE] = np.ones(final[region].shape, np.uint8)
        return values

    finished = commits.flush(final=final_blocks)
    t = time.perf_counter()  # (the flush counts its own time)
    for chunk, region in grid.iter_regions():
        if chunk in finished:
            continue
        if (
            np.all(done[region] == 1)
            and np.array_equal(commits.decided[region], final[region])
            and (
                not coarse or np.array_equal(stored_cert[region], blocks["step_certified"][region])
            )
        ):
            continue  # already final (a resumed run)
        with quiet_zarr():
            write_chunk_fenced(
                store, grid.block_index(chunk), region, final_blocks(region), epoch, last=DONE,
                check=check_region,
            )  # fmt: skip
        commits.commits += 1
    report.writes_s = commits.seconds + time.perf_counter() - t
    report.commits = commits.commits
    report.untrusted = int(final.sum())
    report.seeds = int(np.count_nonzero(seeded))
    report.disagree = int(np.count_nonzero((final == FULL) & (full != screen)))
    report.wall_s = time.perf_counter() - t0
    return report


def _log(msg: str) -> None:
    print(msg, file=sys.stdout, flush=True)


def layout(cfg: Config, records: Records) -> Layout:
    """The layout of a multi-fidelity store: the metric records, then the screen's variables
    (``variables``) with ``decided_by`` completed by the full pass."""
    screen, decider = (K.MODELS[f] for f in cfg.model.forms)
    if cfg.coarse_screen:
        mf = cfg.multifidelity
        attrs = {
            "model_form": f"multifidelity: {screen.label} at screen_dt = {cfg.screen_dt:g} s "
            f"where trusted, at dt = {cfg.integrator.dt:g} s elsewhere",
            "dt": cfg.integrator.dt,
            "screen": "coarse",
            "screen_dt": cfg.screen_dt,
            "step_check": mf.step_check,
            "pilot_fraction": mf.pilot_fraction,
            "margin_quantile": mf.margin_quantile,
        }
    else:
        attrs = {
            "model_form": f"multifidelity: {screen.label} where trusted, {decider.label} elsewhere",
            "dt": cfg.integrator.dt,
            "averaged_dt": cfg.integrator.averaged_dt,
        }
    return Layout(records.metrics, variables(cfg), attrs, later="decided_by")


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
