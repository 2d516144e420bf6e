"""Dask worker preload: `dask worker ADDRESS --nthreads 1 --preload sweep.worker`.

Loaded when a worker process starts, before any task and before JAX: a one-thread worker
claims a free core of its host and pins itself to it (``sweep.tasks.claim_core``), so that
each worker's XLA thread pool runs on its own core (unpinned, two workers on two cores fight
over both). Workers of a local cluster that `sweep run` starts ignore SIGINT, SIGTERM and
SIGHUP: a Ctrl-C in the terminal reaches every process of the foreground group, and a batch
system signals every process of a job, but the client alone decides how the run stops (it
closes its workers through their nanny, which kills a worker that does not close in time),
without a traceback or a leaked-semaphore warning from each of them.
"""

from __future__ import annotations

import os
import signal

#: set in the environment of the workers of a LocalCluster started by `sweep run`
LOCAL_ENV = "MAGPEND_SWEEP_LOCAL_WORKER"


def dask_setup(worker) -> None:
    """Dask preload hook: runs in the worker process's main thread when it starts."""
    import kernels

    kernels.configure_jax()  # float64 (and the CPU's XLA flags) before JAX is imported
    if os.environ.get(LOCAL_ENV) == "1":
        sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        for sig in sigs:
            signal.signal(sig, signal.SIG_IGN)  # discards one that is pending
        signal.pthread_sigmask(signal.SIG_UNBLOCK, sigs)  # blocked since the spawn
        return  # local workers are pinned by name (sweep.tasks.JaxSetup)
    if getattr(worker, "state", None) is not None and worker.state.nthreads == 1:
        from .tasks import claim_core

        claim_core()
