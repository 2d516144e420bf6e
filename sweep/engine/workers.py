"""Where the chunk tasks run: a client of a new LocalCluster, of a scheduler or of a batch
cluster, and the setup every worker runs when it joins."""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path
from typing import Any

import kernels

from ..config import ClusterSection, Config, ConfigError
from .interrupts import blocked_signals

#: set in the environment of the workers of a LocalCluster started by `sweep run`
LOCAL_ENV = "MAGPEND_SWEEP_LOCAL_WORKER"


def dask_setup(worker) -> None:
    """The Dask preload hook of ``sweep.worker``: runs in the worker process's main thread
    when it starts, before any task and before JAX.

    A one-thread worker of another scheduler claims a free core of its host and pins itself
    to it (``claim_core``), so that each worker's XLA thread pool runs on its own core.
    Workers of a local cluster that `sweep run` starts ignore SIGINT, SIGTERM and SIGHUP: a
    Ctrl-C in the terminal reaches every process of the foreground group, and a batch system
    signals every process of a job, but the client alone decides how the run stops (it closes
    its workers through their nanny, which kills a worker that does not close in time).
    """
    kernels.configure_jax()  # float64 (and the CPU's XLA flags) before JAX is imported
    if os.environ.get(LOCAL_ENV) == "1":
        sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        for sig in sigs:
            signal.signal(sig, signal.SIG_IGN)  # discards one that is pending
        signal.pthread_sigmask(signal.SIG_UNBLOCK, sigs)  # blocked since the spawn
        return  # local workers are pinned by name (JaxSetup)
    if getattr(worker, "state", None) is not None and worker.state.nthreads == 1:
        claim_core()


def make_client(scheduler: str | None, workers: int, stack, cfg: Config | None = None):
    """A distributed Client: to ``scheduler``, to the batch cluster of cfg's [cluster], or to
    a new LocalCluster of ``workers``.

    Raises
    ------
    ConfigError
        No Dask scheduler answers at ``scheduler`` within cluster.connect_timeout (connect
        and handshake together, ``check_scheduler_answers``): one line naming the address.
    """
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        timeout = (cfg.cluster if cfg is not None else ClusterSection()).connect_timeout
        check_scheduler_answers(scheduler, timeout)
        try:
            with dask.config.set({"distributed.comm.timeouts.connect": f"{timeout}s"}):
                client = Client(scheduler, timeout=f"{timeout}s")
        except (OSError, TimeoutError) as err:
            raise ConfigError(
                f"the Dask scheduler at {scheduler!r} did not take this client within "
                f"{timeout:g} s: {_first_line(err)}"
            ) from None
        return stack.enter_context(client)
    if cfg is not None and cfg.cluster.kind in ("slurm", "pbs"):
        from .cluster import batch_client

        return batch_client(cfg, stack)
    start_resource_tracker()
    preload = [*dask.config.get("distributed.worker.preload", []), "sweep.worker"]
    # the workers are spawned by threads of the cluster's event loop, which inherit this
    # thread's signal mask: blocked while it starts, a Ctrl-C cannot reach a worker before its
    # preload ignores it (sweep.worker), and reaches this thread once the cluster is up
    with dask.config.set(LOCAL_CLUSTER_CONFIG), blocked_signals():
        cluster = stack.enter_context(
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address="127.0.0.1:0",  # no fixed port: runs side by side never clash
                silence_logs=logging.CRITICAL,  # a failing chunk is reported by the client
                preload=preload,
                env={LOCAL_ENV: "1"},
            )
        )
    return stack.enter_context(Client(cluster))


#: the longest a connect attempt of the probe may take beyond cluster.connect_timeout: the
#: TCP connect ends at the timeout (refused, unreachable) before the deadline does, so a
#: deadline that passes means the peer accepted and did not answer
_DEADLINE_MARGIN_S = 1.0


def check_scheduler_answers(address: str, timeout: float) -> None:
    """Return once a Dask scheduler at ``address`` answers its identity call; else
    ConfigError naming the address, within ``timeout`` + 1 s (cluster.connect_timeout).

    distributed's ``connect`` retries the TCP connect until its timeout, then waits for the
    peer's handshake without one (distributed.comm.timeouts.tcp is TCP keepalive, which a
    live peer always answers): a port that accepts and stays silent, an HTTP server or a
    dashboard would hold ``Client(address)`` for good. Here connect, handshake and the
    identity call run under one deadline, in an event loop of their own (a thread).
    """
    import asyncio
    import threading

    from distributed.comm import CommClosedError

    outcome: dict[str, Any] = {}

    async def identity() -> Any:
        from distributed.comm import connect
        from distributed.security import Security

        args = Security().get_connection_args("client")
        comm = await connect(address, timeout=timeout, **args)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    def probe() -> None:
        try:
            deadline = timeout + _DEADLINE_MARGIN_S
            outcome["reply"] = asyncio.run(asyncio.wait_for(identity(), deadline))
        except BaseException as err:  # reported by the caller's thread
            outcome["error"] = err

    if address.startswith("inproc://"):
        return  # an address of this process: nothing on a socket can hold it
    thread = threading.Thread(target=probe, name="sweep-scheduler-probe", daemon=True)
    thread.start()
    thread.join(timeout + _DEADLINE_MARGIN_S + 5.0)  # the loop's own deadline ends it first
    where = f"--scheduler / cluster.address = {address!r}"
    err = outcome.get("error")
    if thread.is_alive() or isinstance(err, TimeoutError):
        raise ConfigError(
            f"{where}: it accepted the connection but no Dask scheduler answered within "
            f"{timeout:g} s (cluster.connect_timeout); is it the scheduler's address and port?"
        )
    if isinstance(err, CommClosedError):
        raise ConfigError(
            f"{where}: not a Dask scheduler (it closed the connection in the handshake: "
            f"{_first_line(err)})"
        )
    if isinstance(err, OSError):
        cause = _first_line(err.__cause__ or err)  # connect's last attempt: refused, ...
        raise ConfigError(f"{where}: cannot connect within {timeout:g} s ({cause})")
    if err is not None:
        raise ConfigError(
            f"{where}: not a Dask scheduler (the handshake failed: {_first_line(err)})"
        )
    reply = outcome.get("reply")
    kind = reply.get("type") if isinstance(reply, dict) else None
    if not isinstance(kind, str) or kind in ("Worker", "Nanny"):
        what = f"a Dask {kind.lower()}" if isinstance(kind, str) else "no Dask server"
        raise ConfigError(f"{where}: {what} answers there, not a Dask scheduler")


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:200]}" if text else type(err).__name__


def start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker now, ignoring SIGHUP (it ignores SIGINT and
    SIGTERM itself): killed by the SIGHUP of a closed terminal, it would be relaunched with
    a traceback per semaphore it no longer knows about. It still cleans up the semaphores
    of a worker that died (a poisoned chunk), without a warning: the run reports the death."""
    import signal
    import threading
    from multiprocessing import resource_tracker

    quiet = "ignore:resource_tracker:UserWarning"
    old_env = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = f"{old_env},{quiet}" if old_env else quiet
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN) if main else None  # survives exec
    try:
        resource_tracker.ensure_running()
    finally:
        if main:
            signal.signal(signal.SIGHUP, old)
        if old_env is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = old_env


#: a local cluster has one core per worker and nothing to spare: no statistical profiler
#: sampling the task threads every 10 ms, no work stealing (the scheduler queues the tasks and
#: hands one to each worker as it frees up): both take throughput from the workers' cores
#: (benchmarks/RESULTS.md L27).
#: A task whose worker dies fails at once (KilledWorker): the engine's own retries, with
#: backoff, decide what happens next; each one-thread worker holds one task at a time, so a
#: task that kills its worker takes no innocent queued task with it.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.scheduler.work-stealing": False,
    "distributed.scheduler.allowed-failures": 0,
    "distributed.scheduler.worker-saturation": 1.0,
}


def quiet_logs() -> None:
    """A run that stops closes its workers without the tracebacks of their shutdown."""
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def setup_worker_process(core: int | None = None) -> None:
    """What makes a process a sweep worker: pinned to ``core`` (if given) before JAX starts,
    ``kernels.configure_jax()`` (float64 on, checked; the CPU's XLA flags), the persistent
    compilation cache on. JaxSetup runs it on every Dask worker; the engine-overhead
    benchmark runs it in its baseline pool.

    Raises
    ------
    RuntimeError
        JAX float64 is still off (JAX computed in this process before the setup ran).
    """
    if core is not None:
        pin_process(core)
    kernels.configure_jax()
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError("JAX float64 is off on this worker after kernels.configure_jax()")
    enable_compile_cache()


#: environment variable naming the persistent compilation cache of the workers ("off": none)
CACHE_ENV = "MAGPEND_SWEEP_JAX_CACHE"


def compile_cache_dir() -> Path | None:
    """Where workers keep compiled XLA programs between runs: $MAGPEND_SWEEP_JAX_CACHE, else
    $XDG_CACHE_HOME/magpend-sweep/jax (~/.cache/...); None if that variable is "off"/"0"."""
    value = os.environ.get(CACHE_ENV, "").strip()
    if value.lower() in ("off", "0", "false", "no", "none"):
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "magpend-sweep" / "jax"


def enable_compile_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in this process (before its first compile).

    Each worker otherwise compiles the chunk batch and every compaction bucket afresh at every
    run (the cost: benchmarks/RESULTS.md); a cached program loads instead, and is the same
    executable (the key covers the program, the XLA flags and the jax version). A
    cache dir set by the user (JAX_COMPILATION_CACHE_DIR) is left alone.

    Returns
    -------
    Path or None
        The cache folder, or None when off ($MAGPEND_SWEEP_JAX_CACHE=off) or not writable.
    """
    import jax

    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    path = compile_cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # read-only home: compile as before
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def pin_process(core: int) -> bool:
    """Pin every thread of this process to one CPU core (Linux; elsewhere a no-op -> False).

    sched_setaffinity(0) would pin only the calling thread, so each thread id of the process
    is pinned; threads started later (XLA's pool) inherit the affinity of their creator.

    Parameters
    ----------
    core : int
        A CPU number of this process's affinity set.

    Returns
    -------
    bool
        True where the platform can pin.
    """
    if not hasattr(os, "sched_setaffinity"):
        return False
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, {core})
        except OSError:  # a thread that ended meanwhile
            pass
    return True


#: the core this process claimed (claim_core) and the open lock file that holds the claim
_CLAIM: dict[str, Any] = {}


#: environment variable that turns core claiming off for external workers ("off")
PIN_ENV = "MAGPEND_SWEEP_PIN"


def claim_core() -> int | None:
    """Claim a free core of this host for this process and pin to it; returns the core.

    Each core of the process's affinity set (a batch job's cpuset, or the whole machine) has
    a lock file in a per-user folder of the host's temporary directory; the process takes the
    first one it can ``flock`` and keeps it open until it exits, when the kernel frees it for
    the next worker. None (nothing pinned) when every core is taken (more workers than cores:
    the OS spreads them), when the process may run on one core only, or when
    MAGPEND_SWEEP_PIN=off. Idempotent.
    """
    import fcntl
    import tempfile

    if "core" in _CLAIM:
        return _CLAIM["core"]
    if os.environ.get(PIN_ENV, "").strip().lower() in ("off", "0", "no", "false"):
        return None
    if not hasattr(os, "sched_getaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        return None
    folder = Path(tempfile.gettempdir()) / f"magpend-sweep-cores-{os.getuid()}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return None
    for core in cores:
        try:
            fd = os.open(folder / f"core{core}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _CLAIM.update(core=core, fd=fd)
        pin_process(core)
        return core
    return None


def local_cores(workers: int) -> list[int] | None:
    """The cores to pin ``workers`` local workers to, one each; None when there are fewer
    usable cores than workers (then the OS spreads them) or no affinity API."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    return cores[:workers] if workers <= len(cores) else None
