"""Where the workers come from: the ``[cluster]`` table and `sweep jobscript`.

``kind = "local"`` (default): a LocalCluster of ``run.workers`` one-thread processes, each
pinned to its own core. ``"scheduler"``: a running Dask scheduler at ``address`` (or
``--scheduler``). ``"slurm"`` / ``"pbs"``: batch jobs submitted through dask-jobqueue, each
job ``cores`` one-thread worker processes (``--nworkers cores --nthreads 1``) that pin
themselves to one core each (``--preload sweep.worker``), with float64 and one BLAS/OpenMP
thread set in the job prologue. The scheduler runs inside `sweep run` (on the login node or
in a small job of its own); ``jobs`` jobs are submitted and the chunks wait until workers
join, so the store is the same however many join, late or early, and whichever leave.
Workers retire before their job's walltime (``jobwatch.lifetime_args``) and the run replaces
jobs that end while chunks remain (``jobwatch.JobWatch``).
"""

from __future__ import annotations

import logging
import shlex
import sys
from typing import Any

from ..config import ClusterSection, Config, ConfigError, load_config
from .jobwatch import JobWatch, lifetime_args, watch

#: environment every batch worker gets (prologue): float64 JAX on the CPU, one thread for
#: the numeric libraries of a one-thread worker (XLA's own pool is bounded by the pinning)
WORKER_ENV = {
    "JAX_ENABLE_X64": "1",
    "JAX_PLATFORMS": "cpu",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

#: printed by `sweep jobscript` where `sweep run` puts the address of its own scheduler
ADDRESS_PLACEHOLDER = "tcp://SCHEDULER-HOST:8786"


def _job_class(kind: str):
    try:
        if kind == "slurm":
            from dask_jobqueue.slurm import SLURMCluster, SLURMJob

            return SLURMJob, SLURMCluster
        from dask_jobqueue.pbs import PBSCluster, PBSJob

        return PBSJob, PBSCluster
    except ImportError:
        raise ConfigError(
            f"cluster.kind = {kind!r} needs dask-jobqueue; install it with "
            "`pip install dask-jobqueue`"
        ) from None


def jobqueue_options(c: ClusterSection) -> dict[str, Any]:
    """Keyword arguments of dask-jobqueue's job/cluster classes for the [cluster] table.

    Every string is one line (``ClusterSection`` refuses control characters), the env
    values and the python are shell-quoted, the directives go without their prefix (which
    dask-jobqueue writes): the script has one header line per directive and one worker
    command line."""
    env = {**WORKER_ENV, **c.env}
    prologue = [*c.prologue, *(f"export {k}={shlex.quote(v)}" for k, v in env.items())]
    opts: dict[str, Any] = {
        "cores": c.cores,
        "processes": c.cores,  # one process per core, so each has one thread
        "memory": c.job_memory,
        "walltime": c.walltime,
        "queue": c.queue,
        "account": c.account,
        "job_name": "magpend-sweep",
        "job_script_prologue": prologue,
        "worker_extra_args": ["--preload", "sweep.worker", *lifetime_args(c.walltime)],
        "python": shlex.quote(c.python or sys.executable),
        "job_extra_directives": c.directive_options(),
        "death_timeout": 120,
        "nanny": True,
    }
    if c.interface:
        opts["interface"] = c.interface
    return opts


def job_script(cfg: Config, address: str | None = None) -> str:
    """The job script `sweep run` submits for cfg's [cluster] (kind slurm or pbs)."""
    c = cfg.cluster
    if c.kind not in ("slurm", "pbs"):
        raise ConfigError(
            f"cluster.kind = {c.kind!r}: `sweep jobscript` needs a batch kind, 'slurm' or 'pbs'"
        )
    job_cls, _ = _job_class(c.kind)
    opts = jobqueue_options(c)
    job = job_cls(scheduler=address or c.address or ADDRESS_PLACEHOLDER, name="worker", **opts)
    return job.job_script()


def batch_client(cfg: Config, stack):
    """Start a dask-jobqueue cluster for cfg's [cluster], submit its jobs, return a Client."""
    from distributed import Client

    c = cfg.cluster
    _, cluster_cls = _job_class(c.kind)
    opts = jobqueue_options(c)
    if c.log_directory:
        opts["log_directory"] = c.log_directory
    # the scheduler's dashboard on a free port, as a local run's: runs side by side never clash
    opts["scheduler_options"] = {"dashboard_address": ":0"}
    cluster = stack.enter_context(cluster_cls(silence_logs=logging.ERROR, **opts))
    cluster.scale(jobs=c.jobs)
    client = stack.enter_context(Client(cluster))
    watch(client, JobWatch(cluster, c, lambda line: print(line, flush=True)))
    return client


def cli_jobscript(args) -> int:
    """`sweep jobscript CONFIG`: print the batch job script of the config's [cluster]."""
    cfg = load_config(args.config, args.overrides)
    print(job_script(cfg), end="")
    if not cfg.cluster.address:
        print(
            f"# (the worker command's {ADDRESS_PLACEHOLDER} becomes the address of the "
            "scheduler that `sweep run` starts)",
            file=sys.stderr,
        )
    return 0
