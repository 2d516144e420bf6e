"""The Dask worker plugin that makes every worker of a run a sweep worker. Apart from
``workers`` so that importing ``sweep`` (the CLI client, `sweep config`, `sweep status`)
does not import distributed."""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

from .workers import claim_core, local_cores, setup_worker_process


def setup_workers(client, pin: bool) -> None:
    """Register the worker setup (float64, compile cache; core pinning: by name for the
    one-thread workers of a LocalCluster this run started, by claiming a free core for the
    one-thread workers of any other scheduler, see JaxSetup)."""

    cores = local_cores(len(client.nthreads())) if pin else None
    client.register_plugin(JaxSetup(cores, claim=not pin))


class JaxSetup(WorkerPlugin):
    """Worker plugin: ``setup_worker_process`` before any task runs, on local and remote
    workers alike.

    ``cores``: for a LocalCluster of one-thread workers, the CPU cores to pin them to (worker
    named k gets ``cores[k]``). Pinned before JAX starts its CPU backend, a worker's XLA
    thread pool has one thread: unpinned, every worker runs a pool as wide as the machine and
    two workers on two cores fight over both (benchmarks/RESULTS.md L22, L27). ``claim``:
    for workers of another scheduler (started by hand or by dask-jobqueue), a one-thread
    worker claims a free core of its host itself
    (``claim_core``), so workers that join late or restart find the cores the others left.
    """

    name = "magpend-sweep-jax-setup"
    idempotent = True

    def __init__(self, cores: list[int] | None = None, claim: bool = False):
        self.cores = cores
        self.claim = claim

    def setup(self, worker=None):
        core = None
        if self.cores and worker is not None and isinstance(worker.name, int):
            core = self.cores[worker.name % len(self.cores)]
        elif self.claim and worker is not None and worker.state.nthreads == 1:
            core = claim_core()
        setup_worker_process(core)
