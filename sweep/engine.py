"""`sweep run` and `sweep status`: chunked sweeps on Dask, written region by region to zarr.

Flow of ``run_sweep``: validate (config, arguments, grid, what is at the store path) before
anything is created; take the store's lock; write the template if the store is new (or
replaced with --overwrite); read the ``done`` mask; submit one task per chunk whose block is
not all done, each integrating its chunk (``evaluate_points``, padded to the chunk capacity so
a worker compiles once) and writing its own region straight from the worker; the client only
receives small summaries, for the progress bar and the final report.

Results are independent of the number of workers, of the scheduler and of resumption: a chunk
is always the same batch (same points, same padding), and the kernels' per-trajectory
arithmetic never looks at other trajectories of the batch.
"""

from __future__ import annotations

import logging
import re
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .config import Config, ConfigError, is_range_table
from .grid import Grid
from .records import Records, pack
from .store import (
    DONE,
    LOCK_NAME,
    StoreLock,
    check_layout,
    chunks_done,
    clear_store,
    create_store,
    inspect_store,
    open_group,
    read_done,
    remove_partials,
    store_variables,
)

# -- validation -------------------------------------------------------------------------------

_ADDRESS = re.compile(r"^([a-z][a-z0-9+.-]*://)?[^\s:/]+(:\d+)?$|^[a-z]+://\S+$")


def default_store(config_path: str | Path) -> Path:
    """default_store(config_path) -> Path("outputs/<config stem>.zarr") (SPEC section 5)."""
    return Path("outputs") / f"{Path(config_path).stem}.zarr"


def check_scheduler(address: str | None) -> str | None:
    """check_scheduler(address) -> the address stripped, or None.

    Raises
    ------
    ConfigError
        Not a scheduler address (tcp://host:port and the like).
    """
    if address is None:
        return None
    if not _ADDRESS.match(address.strip()):
        raise ConfigError(
            f"--scheduler = {address!r}: not a scheduler address; expected e.g. "
            "tcp://127.0.0.1:8786"
        )
    return address.strip()


def check_store_path(info, overwrite: bool, fingerprint: str, cfg: Config | None = None) -> None:
    """check_store_path(info, overwrite, fingerprint, cfg=None) -> None if the run may write
    at ``info.path``.

    Raises
    ------
    ConfigError
        A path that is not a sweep store (unless it is our own empty one with
        ``overwrite``), or another config's store without ``overwrite`` (the message names
        the first keys that differ).
    """
    path = str(info.path)
    if info.kind == "foreign":
        ours = info.path.is_dir() and (info.path / LOCK_NAME).exists()
        if not (overwrite and ours):
            raise ConfigError(
                f"store {path!r} exists and is not a sweep store (no zarr.json with "
                "config_sha256); refusing to write there; choose another path with -o"
            )
    if info.kind == "sweep" and not overwrite:
        old = str(info.attrs.get("config_sha256"))
        if old != fingerprint:
            diff = config_diff(info.attrs.get("config", ""), cfg) if cfg is not None else ""
            raise ConfigError(
                f"store {path!r} holds config_sha256 {old[:16]}..., this config is "
                f"{fingerprint[:16]}...{diff}; use --overwrite to replace it or -o for "
                "another store"
            )


def _flatten(data: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not is_range_table(v):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def config_diff(stored_toml: str, cfg: Config, limit: int = 3) -> str:
    """config_diff(stored_toml, cfg, limit=3) -> " (differs in a.b: old -> new, ...)" between
    a store's config text and ``cfg`` (at most ``limit`` keys named), or "" when equal or
    unreadable."""
    import tomllib

    from .config import config_from_dict

    try:
        old = config_from_dict(tomllib.loads(stored_toml)).model_dump(mode="json")
    except Exception:
        return ""
    new = cfg.model_dump(mode="json")
    for d in (old, new):
        d.get("run", {}).pop("workers", None)
    a, b = _flatten(old), _flatten(new)
    keys = [k for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)]
    if not keys:
        return ""
    parts = [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return f" (differs in {', '.join(parts)}{more})"


# -- running ----------------------------------------------------------------------------------


@dataclass
class RunReport:
    """What a run did: the store, its chunks and points, the chunks done before, one summary
    per chunk computed (``compute_chunk``'s), and wall times (s)."""

    store: Path
    n_chunks: int
    n_points: int
    chunks_before: int = 0
    computed: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    compute_wall_s: float = 0.0
    #: the multi-fidelity sweep's second pass (``sweep.multifidelity.FullPass``), if any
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


def _log(msg: str, stream: TextIO | None = None) -> None:
    print(msg, file=stream or sys.stdout, flush=True)


def _client(scheduler: str | None, workers: int, stack):
    """A distributed Client: to ``scheduler`` or to a new LocalCluster of ``workers``."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as err:
            raise RuntimeError(f"cannot reach the Dask scheduler at {scheduler}: {err}") from None
        return stack.enter_context(client)
    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # the spawned workers inherit it
        cluster = stack.enter_context(
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address="127.0.0.1:0",  # no fixed port: runs side by side never clash
                silence_logs=logging.ERROR,
            )
        )
    return stack.enter_context(Client(cluster))


#: a local cluster has one core per worker and nothing to spare: no statistical profiler
#: sampling the task threads every 10 ms, no work stealing (the scheduler queues the tasks and
#: hands one to each worker as it frees up); together about 5 % of the throughput on 2 cores
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
}


def run_sweep(
    cfg: Config,
    store: str | Path,
    *,
    workers: int = 2,
    scheduler: str | None = None,
    overwrite: bool = False,
    quiet: bool = False,
    name: str = "",
    client=None,
) -> RunReport:
    """run_sweep(cfg, store, *, workers, scheduler, overwrite, quiet) -> RunReport.

    Creates or resumes the store and computes the chunks not yet done, each on a Dask worker
    with the law and metric records of this process (``sweep.records``).

    Parameters
    ----------
    cfg : Config
    store : str or Path
        The zarr store (a folder).
    workers : int
        Worker processes of the LocalCluster started when neither ``scheduler`` nor
        ``client`` is given (each pinned to a core of its own when there are enough).
    scheduler : str, optional
        Address of a running Dask scheduler.
    overwrite : bool
        Replace a store of another config.
    quiet : bool
        No progress bar; one log line per chunk instead.
    name : str
        The config file's name, for the store's history attribute.
    client : distributed.Client, optional
        An existing client to use instead of starting one.

    Returns
    -------
    RunReport

    Raises
    ------
    ConfigError
        Nothing created or changed: a bad grid or argument, a foreign path, a store of
        another config (unless ``overwrite``) or of other metrics, a store in use by another
        run.
    RuntimeError
        A chunk task failed (the others are cancelled; the done chunks stay done).
    """
    from contextlib import ExitStack

    t_start = time.perf_counter()
    store = Path(store)
    if workers < 1:
        raise ConfigError(f"--workers = {workers}: must be >= 1")
    scheduler = check_scheduler(scheduler)
    grid = Grid.from_config(cfg)
    fingerprint = cfg.fingerprint()
    info = inspect_store(store)
    check_store_path(info, overwrite, fingerprint, cfg)
    records = Records.from_config(cfg)  # the law and metric records the tasks carry
    names = store_variables(cfg, records.metric_names)  # every data variable, done included
    if info.kind == "sweep" and not overwrite:
        check_layout(info, grid, names[:-1])  # same config, other layout or metrics

    created_dir = False
    with ExitStack() as stack:
        if info.kind == "absent":
            store.parent.mkdir(parents=True, exist_ok=True)
            try:
                store.mkdir()
                created_dir = True
            except FileExistsError:  # another run made it a moment ago: the lock decides
                pass
        try:
            stack.enter_context(StoreLock(store))
        except BaseException:
            if created_dir:
                _remove_new_dir(store)
            raise
        # under the lock: the store cannot change behind our back any more
        info = inspect_store(store)
        check_store_path(info, overwrite, fingerprint, cfg)
        if info.kind == "sweep" and not overwrite:
            check_layout(info, grid, names[:-1])
        # --overwrite replaces what is not this config's store; this config's store resumes
        fresh = info.kind in ("absent", "empty", "foreign") or (
            info.attrs.get("config_sha256") != fingerprint
            or (info.shape, info.chunks, info.dims) != (grid.shape, grid.chunks, grid.dims)
            or set(info.variables) != set(names)
        )
        # a multi-fidelity sweep: chunks of the averaged pass, then the full pass (its module)
        phased = _phases(cfg)
        finished = False
        if not fresh:
            done = read_done(store)
            remove_partials(store)
            finished = bool(np.all(done == 1))
            if phased is None:
                todo = [int(c) for c in np.flatnonzero(~chunks_done(done, grid))]
            else:
                todo = [] if finished else phased.chunks_to_average(store, grid)
        else:
            todo = list(grid.chunk_ids())
        report = RunReport(store, grid.n_chunks, grid.size, grid.n_chunks - len(todo))
        if not todo and (phased is None or finished):
            report.wall_s = time.perf_counter() - t_start
            return report
        pin = client is None and scheduler is None  # our own LocalCluster
        # A new store's template is written here, in this thread, before any worker starts:
        # writing it in a background thread while this one imported dask raced two imports of
        # dask.utils (Python hands the second importer a partially initialized module,
        # "ImportError: cannot import name ... most likely due to a circular import", about
        # 1 run in 4). No thread of this process imports anything concurrently any more.
        # A store being replaced (--overwrite) is only cleared once the workers are up.
        early = fresh and info.kind in ("absent", "empty")
        if early:
            _fresh_store(store, info, cfg, grid, name, records)
        try:
            if client is None:
                client = _client(scheduler, workers, stack)
            _setup_workers(client, pin)
        except BaseException:
            if early:
                clear_store(store)  # nothing of this run's store stays behind
            if created_dir:
                _remove_new_dir(store)
            raise
        if fresh and not early:
            _fresh_store(store, info, cfg, grid, name, records)
        if phased is None:
            _compute(client, cfg, grid, store, todo, report, quiet, records)
        else:
            if todo:
                _compute(client, cfg, grid, store, todo, report, quiet, records, phased.task)
            report.full_pass = phased.full_pass(client, cfg, grid, store, records, quiet)
    report.wall_s = time.perf_counter() - t_start
    return report


def _phases(cfg: Config):
    """The module that runs a sweep in passes (model.kind = "multifidelity"), else None."""
    if cfg.model.kind != "multifidelity":
        return None
    from . import multifidelity

    return multifidelity


def _remove_new_dir(store: Path) -> None:
    """Undo the mkdir of a store this run created (it holds at most our lock file)."""
    (store / LOCK_NAME).unlink(missing_ok=True)
    try:
        store.rmdir()
    except OSError:
        pass


def _fresh_store(store: Path, info, cfg: Config, grid: Grid, name: str, records) -> None:
    if info.kind != "absent":
        clear_store(store)
    create_store(store, cfg, grid, name, records.metrics)


def _setup_workers(client, pin: bool) -> None:
    """Register the worker setup (float64, compile cache; core pinning only for the
    one-thread workers of a LocalCluster this run started, see tasks.JaxSetup)."""
    from .tasks import JaxSetup, local_cores

    cores = local_cores(len(client.nthreads())) if pin else None
    client.register_plugin(JaxSetup(cores))


def _compute(
    client, cfg, grid, store, todo, report, quiet, records: Records, task=None, what="sweep run"
) -> None:
    """Submit one ``task`` (default ``tasks.compute_chunk``) per chunk of ``todo`` and follow
    them to the end (progress bar and log lines named ``what``, summaries into ``report``)."""
    from distributed import as_completed
    from tqdm.auto import tqdm

    from .tasks import compute_chunk

    task = task or compute_chunk
    blob = pack(records)  # the records travel with every task (sweep.records)
    n_todo_points = sum(grid.chunk_size(c) for c in todo)
    n_workers = len(client.nthreads())
    if n_workers == 0:
        _log(f"{what}: the scheduler has no workers yet; tasks wait until one joins")
    _log(
        f"{what}: {report.store}: {grid.size:,} points in {grid.n_chunks} chunks of "
        f"{grid.chunks} ({report.chunks_before} already done); computing {len(todo)} chunks "
        f"({n_todo_points:,} points) on {n_workers} workers"
    )
    target = str(Path(store).resolve())  # workers may run in another directory
    key = f"{cfg.fingerprint()[:8]}-{uuid.uuid4().hex[:8]}"  # never reuse another run's task
    t0 = time.perf_counter()
    futures = [
        client.submit(task, target, cfg, grid, c, blob, key=f"chunk-{key}-{c}", pure=False)
        for c in todo
    ]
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
        for fut in as_completed(futures):
            try:
                summary = fut.result()
            except Exception as err:
                for f in futures:
                    f.cancel()
                raise RuntimeError(f"a chunk task failed: {type(err).__name__}: {err}") from err
            report.computed.append(summary)
            bar.update(summary["points"])
            if quiet:
                done = len(report.computed)
                elapsed = time.perf_counter() - t0
                _log(
                    f"chunk {summary['chunk']} done: {summary['points']} points in "
                    f"{summary['compute_s']:.1f} s ({done}/{len(todo)} chunks, "
                    f"{elapsed:.0f} s elapsed)"
                )
            fut.release()
    finally:
        bar.close()
    report.compute_wall_s = time.perf_counter() - t0


# -- status -----------------------------------------------------------------------------------


def status_text(store: str | Path) -> str:
    """status_text(store) -> the report of `sweep status` as text.

    Progress, fingerprint, model and law, the success share and status breakdown, success
    by (i0, eta), and one line per metric variable read from its own CF attributes; only done
    points enter the fractions.

    Raises
    ------
    ConfigError
        ``store`` is missing or not a sweep store.
    """
    info = inspect_store(store)
    if info.kind != "sweep":
        what = "does not exist" if info.kind == "absent" else "is not a sweep store"
        raise ConfigError(f"store {str(store)!r} {what}; give the path of a `sweep run` store")
    if info.attrs.get("product") == "compare":  # a `sweep compare` store
        from .compare import summary

        return summary(store)
    g = open_group(store)
    coords = {d: np.asarray(g[d][...]) for d in info.dims}
    grid = Grid(coords, info.chunks)
    done = np.asarray(g[DONE][...]) == 1
    success = np.asarray(g["success"][...])
    status = np.asarray(g["status"][...])
    a = info.attrs
    n_done = int(done.sum())
    lines = [
        f"store            {store}",
        f"config_sha256    {a.get('config_sha256')}",
        f"model            {a.get('model_form', a.get('model'))}, {a.get('magnets')} magnets",
        f"control law      {a.get('control_law')} (target pendulum {a.get('target')})",
        f"integrator       {a.get('integrator')}, dt = {a.get('dt')} s, t_end = "
        f"{a.get('t_end')} s, {a.get('precision')}",
        "grid             "
        + " x ".join(f"{d} {n}" for d, n in zip(grid.dims, grid.shape, strict=True))
        + f", chunks {grid.chunks}",
        f"points           {n_done:,} / {grid.size:,} done ({100 * n_done / grid.size:.1f} %)",
        f"chunks           {int(chunks_done(done.astype(np.uint8), grid).sum())} / "
        f"{grid.n_chunks} done",
    ]
    if n_done:
        frac = success[done].mean()
        lines.append(f"success          {100 * frac:.1f} % of done points")
        meanings = str(g["status"].attrs.get("flag_meanings", "")).split()
        counts = np.bincount(status[done], minlength=len(meanings))
        parts = [
            f"{meanings[i] if i < len(meanings) else i} {100 * c / n_done:.1f} %"
            for i, c in enumerate(counts)
            if c
        ]
        lines.append("status           " + ", ".join(parts))
    if a.get("model") == "multifidelity":
        from .multifidelity import status_lines

        lines.extend(status_lines(g, done))
    if n_done:
        lines.append("")
        lines.extend(_gain_table(grid, done, success))
        lines.append("")
        names = [v for v in a.get("metrics", sorted(info.variables)) if v != DONE]
        names += [v for v in a.get("extra_variables", []) if v in info.variables]
        lines.extend(_metric_table(g, names, done))
    else:
        lines.append("success          - (no point done yet)")
    from .trust import annotation_lines  # `sweep certify` / `sweep refine` results

    extra = annotation_lines(g)
    if extra:
        lines += ["", *extra]
    return "\n".join(lines) + "\n"


def _metric_table(g, names: list[str], done: np.ndarray) -> list[str]:
    """One line per metric variable of the store, over its done points, read from the
    variable's own CF attributes: flags as shares of their meanings, numbers as mean, min and
    max; a declared _FillValue (or NaN) counts as missing."""
    out = ["metrics over done points (missing: no value, e.g. never reached):"]
    for name in names:
        arr = g[name]
        attrs = dict(arr.attrs)
        values = np.asarray(arr[...])[done]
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
        out.append(f"  {name:<14} {text}" + (f"  ({share.strip()})" if share else ""))
    return out


def _gain_table(grid: Grid, done: np.ndarray, success: np.ndarray) -> list[str]:
    """Success (%) of done points by (i0, eta): rows i0, columns eta."""
    axes = tuple(i for i, d in enumerate(grid.dims) if d not in ("i0", "eta"))
    n = done.sum(axis=axes)
    s = np.where(done, success, 0).sum(axis=axes)
    i0, eta = grid.coords["i0"], grid.coords["eta"]
    width = 9
    head = "i0 (A) \\ eta".ljust(14) + "".join(f"{e:>{width}.4g}" for e in eta)
    out = ["success by (i0, eta), % of done points:", head]
    for r, g0 in enumerate(i0):
        cells = [
            f"{100 * s[r, c] / n[r, c]:>{width}.1f}" if n[r, c] else f"{'-':>{width}}"
            for c in range(len(eta))
        ]
        out.append(f"{g0:<14.4g}" + "".join(cells))
    return out
