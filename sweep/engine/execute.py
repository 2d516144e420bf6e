"""`sweep run`: chunked sweeps on Dask, committed chunk by chunk to zarr.

Flow of ``run_sweep``: validate (config, arguments, limits, grid, what is at the store path)
before anything is created; take the store's lock; create the store atomically if it is new
(``sweep.store``), or, for an existing one, verify every chunk its ``done`` mask claims under
the commit lock (``sweep.store.integrity``: damaged chunks are recomputed, a damaged ``done``
block rebuilt from what the data prove); take a new epoch (``sweep.store.fencing``) so that no
task of an earlier run can commit any more; check the numerical environment of the run and
of its workers against the store's and record it (``sweep.engine.environment``: another one is
refused unless ``allow_mixed``); submit the product's chunk task for each chunk
(``sweep.engine.products``: the nominal sweep's integrates its chunk with ``evaluate_points``,
padded to the chunk capacity so a worker compiles once, and commits its own region from the
worker); the client only receives small summaries. Then the product's later pass, if any.

A chunk that fails (an exception, a worker it killed) is retried ``run.retries`` times with a
doubling backoff while the others go on; chunks still failing end the run with exit 1 naming
them and the cause, every other chunk saved. Ctrl-C, SIGTERM and SIGHUP close the workers
quietly and report how many chunks are saved.

Results are independent of the number of workers, of the scheduler and of resumption: a chunk
is always the same batch (same points, same padding), and the kernels' per-trajectory
arithmetic never looks at other trajectories of the batch.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, threshold_warnings
from ..store import (
    DONE,
    Grid,
    Layout,
    StoreLock,
    annotation_variables,
    check_layout,
    check_store_entries,
    chunks_done,
    clear_staging,
    clear_store,
    commit_lock,
    create_new_store,
    inspect_store,
    install_template,
    new_epoch,
    read_done,
    refresh_metadata,
    remove_partials,
    remove_stale_temps,
    temp_sibling,
    update_root_attrs,
    write_template,
)
from .environment import (
    check_environment,
    check_worker_environments,
    environment,
    expectation,
    record_update,
    stored_environment,
)
from .interrupts import Interrupted, ignoring_signals, signal_number
from .jobs import STOP_AFTER_FAILURES, Tasks, log
from .jobwatch import WorkersLost
from .plan import (
    check_grid_given,
    check_scheduler,
    check_size,
    check_store_location,
    check_store_path,
    check_workers,
    layout_workers,
    store_layout,
)
from .products import Product, product_for
from .records import Records, pack
from .status import resume_command
from .workers import make_client, quiet_logs


@dataclass
class RunReport:
    """What a run did: chunks and points computed, steps, time, what it repaired."""

    store: Path
    n_chunks: int
    n_points: int
    chunks_before: int = 0
    computed: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    compute_wall_s: float = 0.0
    repaired: list[int] = field(default_factory=list)
    rebuilt: list[int] = field(default_factory=list)
    failed: dict[int, str] = field(default_factory=dict)
    retried: int = 0
    note: str = ""
    #: the cause that made the run give up on every chunk left ("" if it did not)
    stopped: str = ""
    #: chunks the store holds done at the end of a run with failures (None: not read)
    saved: int | None = None
    #: what ran: "sweep run", "sweep compare" (log lines, progress bar, messages)
    command: str = "sweep run"
    #: the report of a later pass (the multi-fidelity full pass, ``sweep.trust.multifidelity``)
    full_pass: Any = None

    @property
    def chunks_computed(self) -> int:
        return len(self.computed)

    @property
    def points_computed(self) -> int:
        return sum(s["points"] for s in self.computed)

    @property
    def steps(self) -> int:
        return sum(s["steps"] for s in self.computed)


class ChunksFailed(RuntimeError):
    """Chunks that kept failing after their retries (or were given up when every attempt
    failed alike); every other chunk is saved."""

    def __init__(self, report: RunReport, attempts: int, message: str = ""):
        self.report = report
        if message:  # a later pass's own account (its batches are no chunks)
            super().__init__(message)
            return
        failed = report.failed
        saved = report.saved
        if saved is None:
            saved = report.chunks_before + report.chunks_computed
        if report.stopped:
            super().__init__(
                f"stopped after {STOP_AFTER_FAILURES} or more failed attempts in a row "
                f"({report.stopped}); {len(failed)} of {report.n_chunks} chunks are not saved, "
                f"{saved} are; run the same command to resume once the cause is gone"
            )
            return
        causes = "; ".join(f"chunk {c}: {why}" for c, why in sorted(failed.items())[:5])
        more = f"; and {len(failed) - 5} more" if len(failed) > 5 else ""
        super().__init__(
            f"{len(failed)} of {report.n_chunks} chunks failed {attempts} times and are not "
            f"saved ({causes}{more}); {saved} of {report.n_chunks} chunks are saved; run the "
            "same command to retry only the failed ones"
        )


def run_sweep(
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
    product: Product | None = None,
    allow_mixed: bool = False,
) -> RunReport:
    """run_sweep(cfg, store, *, workers, scheduler, overwrite, quiet) -> RunReport.

    Creates or resumes the store and computes every chunk its data do not prove done
    (never computed, or damaged: verified on every resume), each on a Dask worker with the
    law and metric records of this process (``sweep.engine.records``), committed under this run's
    epoch (``sweep.store.fencing``); then the product's later pass, if it has one (the
    multi-fidelity full pass), under the same epoch.

    Parameters
    ----------
    cfg : Config
    store : str or Path
        The zarr store (a folder).
    workers : int, optional
        Worker processes of the LocalCluster started when neither ``scheduler``, a batch
        ``[cluster]`` nor ``client`` is given (default run.workers; each pinned to a core of
        its own when there are enough). A new store is split into at least as many chunks
        as there are workers (``layout_workers``), so a small grid keeps every one busy; a
        store of this sweep keeps its own layout.
    scheduler : str, optional
        Address of a running Dask scheduler (default cluster.address of kind "scheduler").
    overwrite : bool
        Replace a store of another config.
    quiet : bool
        No progress bar; one log line per chunk instead.
    name : str
        The config file's name, for the store's history attribute.
    client : distributed.Client, optional
        An existing client to use instead of starting one.
    yes : bool
        Run a sweep beyond limits.confirm_points / confirm_core_hours (the CLI's --yes).
    command : str
        The `sweep run` command that resumes the store (recorded as ``run_command``).
    invocation : str
        The full command line of this run (`sweep run CONFIG --set ... -o ...`), recorded in a
        new store's ``history`` and ``command_line`` (default `sweep run NAME`).
    product : Product, optional
        What the run computes (default ``product_for(cfg)``: the product that claims cfg,
        ``sweep.trust.compare.PRODUCT`` for `sweep compare`).
    allow_mixed : bool
        Resume a store in another numerical environment (``sweep.engine.environment``: jax,
        jaxlib, XLA_FLAGS, the ISA XLA compiles for, the precision), or with workers of
        several; the store is then marked mixed (``numerics_mixed``). Without it such a run
        is refused before anything changes (EnvironmentMismatch, a ConfigError).

    Returns
    -------
    RunReport

    Raises
    ------
    ConfigError
        Nothing created or changed: a bad grid or argument, a limit exceeded, a foreign path,
        a store of another config (unless ``overwrite``) or of other metrics, a store in use
        by another run, a large sweep without ``yes``, a scheduler address where no Dask
        scheduler answers within cluster.connect_timeout, a store or a worker in another
        numerical environment without ``allow_mixed``, a symbolic link inside the store.
    ChunksFailed
        Chunks kept failing after their retries (or every attempt failed alike); every other
        chunk is saved.
    Interrupted
        Ctrl-C, SIGTERM or SIGHUP: the workers are closed, the chunks committed so far saved.
    RuntimeError
        A read-only store with work left.
    """
    from contextlib import ExitStack

    t_start = time.perf_counter()
    store = Path(store)
    if scheduler is None and cfg.cluster.kind == "scheduler":
        scheduler = cfg.cluster.address
    scheduler = check_scheduler(scheduler)
    local = client is None and scheduler is None and cfg.cluster.kind == "local"
    workers = cfg.run.workers if workers is None else workers
    check_workers(workers, local)
    check_grid_given(cfg)
    check_store_location(store)
    grid = Grid.from_config(cfg, layout_workers(cfg, workers, local, client))
    info = inspect_store(store)
    note = ""
    if not overwrite:
        cfg, grid, note = store_layout(info, cfg, grid)
    fingerprint = cfg.fingerprint()
    check_store_path(info, overwrite, fingerprint, cfg)
    product = product or product_for(cfg)
    records = Records.from_config(cfg)  # the law and metric records the tasks carry
    layout = product.layout(cfg, records)
    names = layout.names
    if info.kind == "sweep" and not overwrite:
        check_layout(info, grid, names)  # same config, other layout or metrics
    resuming = info.kind == "sweep" and not overwrite
    check_size(cfg, grid, yes or resuming, records, layout)
    for line in threshold_warnings(cfg):  # grid rows whose verdict at t = 0 is a tie
        print(line, file=sys.stderr)  # after every check: a refused run prints one line
    remove_stale_temps(store)

    report = RunReport(store, grid.n_chunks, grid.size, note=note, command=product.command)
    if note:
        log(f"{product.command}: {note}")
    created = False
    with ExitStack() as stack:
        lock = None
        epoch = uuid.uuid4().hex
        todo: list[int] = list(grid.chunk_ids())
        replacement = None  # a template folder to swap in once the workers are up
        stored = None  # the numerical environment of the store's chunks (a resume)
        if info.kind == "absent":
            # the new store is complete (template, lock, epoch) before anything else runs
            # here: no thread of this process imports anything concurrently (a template written
            # in a background thread once raced the client's dask import)
            store.parent.mkdir(parents=True, exist_ok=True)
            try:
                lock = create_new_store(
                    store,
                    cfg,
                    grid,
                    name,
                    epoch,
                    command=command,
                    invocation=invocation,
                    layout=layout,
                )
                created = True
                stack.callback(lock.release)
            except FileExistsError:  # another run made it a moment ago: the lock decides
                lock = None
        if lock is None:
            lock = StoreLock(store).acquire()
            stack.callback(lock.release)
            # under the lock: the store cannot change behind our back any more
            info = inspect_store(store)
            check_store_path(info, overwrite, fingerprint, cfg)
            if info.kind == "sweep" and not overwrite:
                check_layout(info, grid, names)
            fresh = info.kind in ("absent", "empty", "incomplete", "foreign") or (
                info.attrs.get("config_sha256") != fingerprint
                or (info.shape, info.chunks, info.dims) != (grid.shape, grid.chunks, grid.dims)
                or set(info.variables) != {*names, DONE}
            )
            later = bool(product.later)  # a fresh store: the later pass runs after the chunks
            if fresh:
                replacement = temp_sibling(store)
                stack.callback(shutil.rmtree, replacement, True)
                write_template(
                    replacement, cfg, grid, name, command=command, invocation=invocation,
                    layout=layout,
                )  # fmt: skip
            else:
                stored = stored_environment(info.attrs)

                def same_environment(stored=stored) -> None:
                    # a local run's workers are processes of this machine, in this environment
                    if local:
                        check_environment(str(store), stored, environment(cfg), allow_mixed)

                todo, epoch, later = _plan_resume(
                    store, grid, report, lock.read_only, layout, product.command,
                    same_environment,
                )  # fmt: skip
        else:
            later = bool(product.later)
        report.chunks_before = grid.n_chunks - len(todo)
        if not todo and not later:
            report.wall_s = time.perf_counter() - t_start
            return report
        pin = local  # our own LocalCluster: pinned by name; other workers claim cores
        try:
            try:
                from .worker_plugin import setup_workers  # distributed: once a client runs

                if client is None:
                    client = make_client(scheduler, workers, stack, cfg)
                setup_workers(client, pin)
                envs, mixed = check_worker_environments(
                    client, cfg, str(store), stored, allow_mixed
                )
            except BaseException:
                if created:
                    _remove_created(store)  # nothing of this run's store stays behind
                raise
            if replacement is not None:
                with commit_lock(store) as fd:  # no task of an earlier run commits after this
                    epoch = new_epoch(fd)
                    clear_store(store)
                    install_template(replacement, store)
            if mixed:
                log(f"{product.command}: --allow-mixed: the store is marked mixed")
            with commit_lock(store):  # the attributes and the manifest that binds them
                update_root_attrs(store, record_update(inspect_store(store).attrs, envs, mixed))
                refresh_metadata(store)
            # every task checks its worker's environment (none checked: --allow-mixed)
            records = replace(records, environment=() if allow_mixed else expectation(envs[0]))
            if todo:
                task = product.task
                _compute(client, cfg, grid, store, todo, report, quiet, epoch, records, task)
            if later and not report.failed:  # the later pass needs every chunk's first pass
                report.full_pass = product.later(client, cfg, grid, store, records, epoch, quiet)
        except KeyboardInterrupt as err:
            with ignoring_signals():
                quiet_logs()
                stack.close()  # cancel, close the workers, release the lock
            line = (product.saved or _saved_line)(store, grid)
            raise Interrupted(signal_number(err), line) from None
        except WorkersLost as err:  # a batch run's jobs keep ending (sweep.engine.jobwatch)
            with ignoring_signals():
                quiet_logs()
                stack.close()
            raise WorkersLost(_lost_line(err, store, grid, command)) from None
    report.wall_s = time.perf_counter() - t_start
    if report.failed:
        _count_saved(store, grid, report, layout)
    if report.failed:
        raise ChunksFailed(report, cfg.run.retries + 1)
    return report


def _count_saved(store: Path, grid: Grid, report: RunReport, layout: Layout) -> None:
    """What a run with failures saved, read from the store once its workers are gone: a task
    cancelled after the run gave up may still have committed its chunk (its epoch was this
    run's), so the chunks the store holds done are saved, and not failed. A chunk of a store
    with a later pass is saved once its first pass's last variable is committed."""
    from ..store import chunk_file, key_separator

    try:
        if layout.later:
            last = [n for n in layout.names if n != layout.later][-1]
            sep = key_separator(store, last)
            done = np.array(
                [chunk_file(store, last, grid.block_index(c), sep).is_file()
                 for c in grid.chunk_ids()]
            )  # fmt: skip
        else:
            done = chunks_done(read_done(store), grid)
    except Exception:  # an unreadable done: the report's own count stands
        return
    for chunk in [c for c in report.failed if done[c]]:
        del report.failed[chunk]
    report.saved = int(done.sum())


def _plan_resume(
    store: Path,
    grid: Grid,
    report: RunReport,
    read_only: bool,
    layout: Layout,
    what: str = "sweep run",
    before_change=None,
):
    """Verify a store of this sweep under the commit lock (its annotations too; first, what
    a killed annotation writer or task left is removed under a new epoch); if anything
    is to be computed or repaired, or a later pass is to finish, call ``before_change`` (a
    check that may refuse the run), take a new epoch (fencing every earlier run's task) and
    repair the store. Returns (chunks to compute, epoch, whether the later pass runs)."""
    from ..store import (
        annotation_leftovers,
        apply_repair,
        describe,
        settle_annotations,
        verify_store,
    )

    with commit_lock(store) as fd:
        writable = not read_only and fd is not None and os.access(store, os.W_OK)
        if writable and annotation_leftovers(store):  # a killed writer's files: removed
            new_epoch(fd)
            clear_staging(store)
            settle_annotations(store)
        optional = annotation_variables(store)
        result = verify_store(store, grid, layout.names, later=layout.later, optional=optional)
        todo = result.todo
        later = bool(layout.later) and bool(todo or result.staged or result.damaged)
        report.repaired = [c.chunk for c in result.damaged]
        report.rebuilt = [c.chunk for c in result.rebuilt]
        for c in (*result.damaged, *result.rebuilt, *result.annotations):
            log(f"{what}: verify: {describe(c, grid)}")
        if result.damaged:
            log(f"{what}: verify: {len(result.damaged)} damaged chunks are computed again")
        if not todo and not later and result.clean:
            return [], "", False
        if before_change is not None:
            before_change()
        check_store_entries(store)  # nothing is deleted or renamed through a link
        if read_only or fd is None or not os.access(store, os.W_OK):
            raise RuntimeError(
                f"store {str(store)!r} is read-only and {len(todo)} of {grid.n_chunks} chunks "
                "are not done (or damaged); make it writable to resume it"
            )
        epoch = new_epoch(fd)
        clear_staging(store)  # first: a linked staging folder is replaced before any staging
        apply_repair(store, result, layout.names, optional)
        if layout.later:
            _reopen_later(store, grid, todo, layout.later)
        remove_partials(store)
    return todo, epoch, later


def _reopen_later(store: Path, grid: Grid, chunks: list[int], later: str) -> None:
    """A store written in two passes: delete the later pass's chunk file of every chunk the
    first pass computes again (a staged chunk with a damaged file, never ``done``: the repair
    keeps its other files). Its marks (a multi-fidelity ``decided_by``: which points hold the
    full model's values) describe values the recomputed chunk no longer holds, so the later
    pass decides every point of it again."""
    from ..store import chunk_file, fsync_dir, key_separator

    sep = key_separator(store, later)
    for c in chunks:
        path = chunk_file(store, later, grid.block_index(c), sep)
        if path.is_file() or path.is_symlink():
            path.unlink()
            fsync_dir(path.parent)


def _remove_created(store: Path) -> None:
    """Undo the creation of a store this run made (before any chunk was computed)."""
    shutil.rmtree(store, ignore_errors=True)


def _lost_line(err: WorkersLost, store: Path, grid: Grid, command: str) -> str:
    """What ended a batch run without workers, what the store holds, the resume command."""
    try:
        n = int(chunks_done(read_done(store), grid).sum())
    except Exception:
        n = 0
    resume = resume_command({"run_command": command} if command else {}, store)
    return f"{err}; {n} of {grid.n_chunks} chunks saved; resume with: {resume}"


def _saved_line(store: Path, grid: Grid) -> str:
    try:
        n = int(chunks_done(read_done(store), grid).sum())
    except Exception:
        n = 0
    return f"interrupted: {n} of {grid.n_chunks} chunks saved; run the same command to resume"


def _compute(client, cfg, grid, store, todo, report, quiet, epoch, records: Records, task) -> None:
    """Submit one ``task`` (default ``tasks.compute_chunk``; signature (store, cfg, grid,
    chunk, records, epoch)) per chunk of ``todo``, with retries (``Tasks``), and follow them
    to the end: progress bar and log lines named ``report.command``, summaries, failures and
    retries into ``report``."""
    from tqdm.auto import tqdm

    what = report.command
    blob = pack(records)  # the records travel with every task (sweep.engine.records)
    n_todo_points = sum(grid.chunk_size(c) for c in todo)
    n_workers = len(client.nthreads())
    if n_workers == 0:
        log(f"{what}: the scheduler has no workers yet; tasks wait until one joins")
    log(
        f"{what}: {report.store}: {grid.size:,} points in {grid.n_chunks} chunks of "
        f"{grid.chunks} ({report.chunks_before} already done); computing {len(todo)} chunks "
        f"({n_todo_points:,} points) on {n_workers} workers"
    )
    target = str(Path(store).resolve())  # workers may run in another directory
    key = f"{cfg.fingerprint()[:8]}-{uuid.uuid4().hex[:8]}"  # never reuse another run's task

    def submit(chunk: int, attempt: int):
        return client.submit(
            task, target, cfg, grid, chunk, blob, epoch,
            key=f"chunk-{key}-{chunk}-{attempt}", pure=False,
        )  # fmt: skip

    jobs = Tasks(client, cfg.run, submit, label=what)
    t0 = time.perf_counter()
    for c in todo:
        jobs.add(c)
    bar = tqdm(
        total=n_todo_points,
        unit="pt",
        unit_scale=True,
        desc=what,
        disable=quiet,
        dynamic_ncols=True,
        smoothing=0.1,
        file=sys.stderr,
    )
    try:
        for _, summary in jobs.results():
            report.computed.append(summary)
            bar.update(summary["points"])
            if quiet:
                done = len(report.computed)
                elapsed = time.perf_counter() - t0
                log(
                    f"chunk {summary['chunk']} done: {summary['points']} points in "
                    f"{summary['compute_s']:.1f} s ({done}/{len(todo)} chunks, "
                    f"{elapsed:.0f} s elapsed)"
                )
    except BaseException:
        jobs.cancel()
        raise
    finally:
        bar.close()
        report.failed.update(jobs.failed)
        report.retried += jobs.retried
        report.stopped = report.stopped or jobs.stopped
    report.compute_wall_s = time.perf_counter() - t0


def report_run(store: Path, report: RunReport) -> int:
    """Print what a run did (the last lines of `sweep run`, `sweep repair`, `sweep compare`);
    returns 0."""
    what = report.command
    if not report.computed and report.full_pass is None:
        log(
            f"{what}: {store} is complete ({report.n_points:,} points, {report.n_chunks} "
            "chunks); nothing to do"
        )
    else:
        n_done = int(np.count_nonzero(read_done(store)))
        if report.computed:
            rate = report.steps / report.compute_wall_s if report.compute_wall_s else math.nan
            succ = sum(s["success"] for s in report.computed)
            trajectories = sum(s.get("trajectories", s["points"]) for s in report.computed)
            per = "" if trajectories == report.points_computed else f" x samples = {trajectories:,}"
            log(
                f"{what}: computed {report.chunks_computed} chunks "
                f"({report.points_computed:,} points{per}, {report.steps:.3e} trajectory-steps) "
                f"in {report.wall_s:.1f} s ({rate:.3e} steps/s); success "
                f"{100 * succ / trajectories:.1f} % of " + ("the trajectories" if per else "them")
            )
        if report.full_pass is not None:
            log(f"{what}: {report.full_pass.line()}")
        log(f"{what}: store {store}: {n_done:,} of {report.n_points:,} points done")
    log(f'open it with: xarray.open_zarr("{store}")')
    return 0
