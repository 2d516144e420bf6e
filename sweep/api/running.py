"""``sweep.run``: a sweep from Python that returns its Dataset, in memory or from a store.

Where the chunks run. ``workers=N`` starts a LocalCluster of N worker processes, as `sweep
run` does. Dask starts them with multiprocessing's ``spawn`` method (distributed's
``distributed.worker.multiprocessing-method``), whose children re-run the parent's
``__main__`` from its file: a script without an ``if __name__ == "__main__":`` guard would
start the sweep again in every worker, and a script read from stdin has no file (the
worker's start fails: "Nanny failed to start"). While the cluster runs, the ``__main__``
module's ``__file__`` and ``__spec__`` are therefore hidden, so that the workers import only
the engine (its tasks travel by reference to ``sweep`` modules, never to ``__main__``); the
client process never imports JAX (each worker sets itself up: ``kernels.configure_jax()``
before its JAX starts). ``workers=0``, and the default for a grid of at most
``IN_PROCESS_POINTS`` points, computes in this process instead: a Dask cluster of one
thread, after ``kernels.configure_jax()`` here (JAX must not have computed in float32 in this
process before), with no core pinning. Either way the chunks are the same batches, so the
values are the same.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import Config, ConfigError
from .configs import resolve

if TYPE_CHECKING:
    import xarray as xr

#: the largest grid ``sweep.run`` computes in this process unless ``workers`` is given
IN_PROCESS_POINTS = 20_000


@contextlib.contextmanager
def main_left_alone() -> Iterator[None]:
    """Hide ``__main__``'s ``__file__`` and ``__spec__`` while the block runs, so that a
    process spawned meanwhile does not run the main script again (multiprocessing's spawn
    preparation reads them); restored after."""
    main = sys.modules.get("__main__")
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if main and k in main.__dict__}
    try:
        if main is not None:
            main.__dict__.pop("__file__", None)
            main.__dict__["__spec__"] = None
        yield
    finally:
        if main is not None:
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(saved)


@contextlib.contextmanager
def in_process_client():
    """A Dask client of one thread in this process, JAX set up here first (float64, the
    compile cache); no core is claimed (``MAGPEND_SWEEP_PIN=off`` while it runs)."""
    from distributed import Client, LocalCluster

    from ..engine.workers import PIN_ENV, setup_worker_process

    setup_worker_process()  # RuntimeError where JAX already computed in float32 here
    old = os.environ.get(PIN_ENV)
    os.environ[PIN_ENV] = "off"
    try:
        cluster = LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0",
            silence_logs=logging.CRITICAL,  # a failing chunk is reported by the run
        )  # fmt: skip
        with cluster, Client(cluster) as client:
            yield client
    finally:
        if old is None:
            os.environ.pop(PIN_ENV, None)
        else:
            os.environ[PIN_ENV] = old


def grid_points(cfg: Config) -> int:
    return math.prod(len(v) for v in cfg.grid_coords().values())


def compute(cfg: Config, store: Path, name: str, *, workers, scheduler, client, progress, shown):
    """Create or resume ``store`` with ``sweep.engine.execute.run_sweep`` (the RunReport);
    ``progress=False``: nothing printed."""
    from ..engine.execute import run_sweep

    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)):
        raise ConfigError(f"workers={workers!r}: allowed: None, 0 (this process) or an int >= 1")
    remote = client is not None or scheduler is not None or cfg.cluster.kind != "local"
    small = workers is None and grid_points(cfg) <= IN_PROCESS_POINTS
    here = not remote and (workers == 0 or small)
    invocation = f"sweep.run({name!r}, {shown!r})" if shown else f"sweep.run({name!r})"
    with contextlib.ExitStack() as stack:
        if not progress:  # the run's lines (the engine's log) go nowhere
            stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
            with warnings.catch_warnings():  # no widget advice for a bar that is not shown
                warnings.simplefilter("ignore")
                import tqdm.auto  # noqa: F401
        if here:
            client = stack.enter_context(in_process_client())
            workers = None
        elif not remote:
            stack.enter_context(main_left_alone())
        return run_sweep(
            cfg, store, workers=workers, scheduler=scheduler, client=client, quiet=not progress,
            name=name, invocation=invocation,
        )  # fmt: skip


def run(
    config: Any,
    store: str | os.PathLike | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    progress: bool = True,
    set: Mapping[str, Any] | None = None,  # the CLI's --set
    **overrides: Any,
) -> xr.Dataset:
    """run(config, store=None, *, workers, scheduler, client, progress, set, **overrides) ->
    the sweep's Dataset.

    Parameters
    ----------
    config : str, os.PathLike, dict or Config
        A TOML file, TOML text, TOML data or a Config.
    store : str or os.PathLike, optional
        The zarr store: created, or resumed as `sweep run` resumes it (only the chunks its
        data do not prove done are computed). None: computed in a temporary store, loaded
        into memory, the store removed (the same variables, fill values and attributes).
    workers : int, optional
        0: this process. N: a LocalCluster of N worker processes. None: this process for
        a grid of at most IN_PROCESS_POINTS points, else run.workers processes.
    scheduler : str, optional
        The address of a running Dask scheduler.
    client : distributed.Client, optional
        A client to compute on.
    progress : bool
        A tqdm.auto progress bar (a widget in Jupyter) and the run's lines; False: silent.
    set : mapping, optional
        The CLI's --set keys with Python values, e.g. ``{"grid.E0": [8.0, 16.0]}``.
    **overrides
        The same keys with ``__`` for the dot: ``grid__E0=[8.0, 16.0]``.

    Returns
    -------
    xarray.Dataset
        As ``sweep.open`` reads a store (lazy with a store, in memory without); metrics of a
        point not computed are NaN, ``done`` says which points are.

    Raises
    ------
    ConfigError
        A bad config, override or argument (nothing created).
    sweep.engine.execute.ChunksFailed, sweep.engine.interrupts.Interrupted
        As `sweep run`: every chunk committed so far is saved.
    """
    from .opening import open as open_store

    cfg, _, name = resolve(config, set, overrides)
    kw = {"workers": workers, "scheduler": scheduler, "client": client, "progress": progress}
    if store is not None:
        compute(cfg, Path(store), name, shown=str(store), **kw)
        return open_store(store)
    tmp = Path(tempfile.mkdtemp(prefix="magpend-sweep-"))
    try:
        path = tmp / "sweep.zarr"
        compute(cfg, path, name, shown="", **kw)
        ds = open_store(path)
        ds.load()
        ds.close()
        return ds
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
