"""The one way the tests start processes: the `sweep` console script (`sweep`, or started
in its own process group by `start_sweep`), a `dask scheduler` and `dask worker`s as separate
processes (`DaskProcesses`), process groups that must be gone, and the reference values every
disturbed store must end up with."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
BIN = Path(sys.executable).parent
FAULTS = Path(__file__).resolve().parent / "_faults.py"


def sweep_command() -> list[str]:
    """The installed `sweep` script next to this interpreter, else `python -m sweep.cli`."""
    script = BIN / "sweep"
    return [str(script)] if script.exists() else [sys.executable, "-m", "sweep.cli"]


def env(**extra: str) -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), e.get("PYTHONPATH")) if p)
    e.setdefault("JAX_PLATFORMS", "cpu")
    e.update(extra)
    return e


def sweep(*args: str | os.PathLike, cwd: Path, timeout: float = 240, **kw):
    """`sweep ARGS` in ``cwd`` on the CPU, as a subprocess; returns the CompletedProcess
    (text output; ``env=`` replaces the environment of `env()`)."""
    return subprocess.run(
        [*sweep_command(), *map(str, args)],
        cwd=cwd,
        env=kw.pop("env", None) or env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        **kw,
    )


def start_sweep(*args: str | os.PathLike, cwd: Path, log: Path, extra_env=None):
    """`sweep ARGS` started in its own session (its own process group); output to ``log``."""
    out = open(log, "w")
    proc = subprocess.Popen(
        [*sweep_command(), *map(str, args)],
        cwd=cwd,
        env=extra_env or env(),
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    proc.log = out  # type: ignore[attr-defined]
    return proc


def chunks_done(store: Path) -> int:
    """Chunks whose done block is all ones (0 while the store does not exist yet)."""
    from sweep.store import chunks_done as per_chunk
    from sweep.store import inspect_store, read_done

    info = inspect_store(store)
    if info.kind != "sweep":
        return 0
    from sweep.store import Grid, open_group

    try:
        g = open_group(store)
        grid = Grid({d: np.asarray(g[d][...]) for d in info.dims}, info.chunks)
        return int(per_chunk(read_done(store), grid).sum())
    except Exception:
        return 0


def tree(path: Path) -> set[str]:
    """Every file and folder under ``path``, relative to it."""
    return {str(p.relative_to(path)) for p in path.rglob("*")}


def wait_for(predicate, timeout: float, what: str, proc=None, poll: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended (rc {proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def wait_group_gone(pgid: int, timeout: float = 30) -> None:
    """Fail unless every process of group ``pgid`` has ended (no orphaned worker)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        # zombies of an exited group leader's children are reaped by init: ignore them
        state = subprocess.run(
            ["ps", "-o", "stat=", "-g", str(pgid)], capture_output=True, text=True
        ).stdout.split()
        if state and all(s.startswith("Z") for s in state):
            return
        time.sleep(0.1)
    os.killpg(pgid, signal.SIGKILL)
    raise AssertionError(f"processes of group {pgid} outlived their run")


def sigkill_when(proc, predicate, timeout: float, what: str, before_kill=None) -> None:
    """Wait for ``predicate`` while ``proc`` (``start_sweep``) runs, call ``before_kill``, then
    SIGKILL its process group; the process is reaped and its group gone whatever happens."""
    try:
        wait_for(predicate, timeout, what, proc)
        if before_kill is not None:
            before_kill()
        assert proc.poll() is None, "the run ended before it was killed"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        proc.log.close()
    wait_group_gone(proc.pid)


def snapshot(path: Path) -> dict[str, tuple[int, int, str]]:
    """Every file under ``path``: size, mtime (ns) and content hash."""
    out = {}
    for p in sorted(path.rglob("*")):
        if p.is_file():
            st = p.stat()
            out[str(p.relative_to(path))] = (
                st.st_size,
                st.st_mtime_ns,
                hashlib.sha256(p.read_bytes()).hexdigest(),
            )
    return out


def reference(cfg) -> dict[str, np.ndarray]:
    """Every metric of cfg's grid, from one evaluate_points call on all points at once, in
    store dtypes and grid shape: what any store of cfg must hold, value for value."""
    import kernels as K
    from sweep.engine.batch import evaluate_points
    from sweep.store import encode_metrics

    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    points = {d: m.reshape(-1) for d, m in zip(coords, mesh, strict=True)}
    out = evaluate_points(cfg, points)
    shape = tuple(len(v) for v in coords.values())
    return encode_metrics(out, shape, tuple(K.METRICS.values()))


def assert_store_equals(store: Path, ref: dict[str, np.ndarray]) -> None:
    """The store holds ``ref`` everywhere (the stored values themselves, fill values
    included), every point done."""
    import xarray as xr

    ds = xr.open_zarr(store, mask_and_scale=False)
    assert np.all(ds.done.values == 1), f"{int((ds.done.values != 1).sum())} points not done"
    assert set(ref) | {"done"} == set(ds.data_vars), set(ds.data_vars)
    for name, want in ref.items():
        np.testing.assert_array_equal(ds[name].values, want, err_msg=name, strict=True)


class DaskProcesses:
    """A `dask scheduler` and `dask worker`s, each its own process group; all ended by
    ``close``."""

    def __init__(self, folder: Path, extra_env: dict[str, str] | None = None):
        self.folder = folder
        self.env = env(**(extra_env or {}))
        self.procs: list[subprocess.Popen] = []
        self.logs: list = []
        self.address = ""

    def _start(self, *args: str, extra_env=None) -> subprocess.Popen:
        log = open(self.folder / f"dask{len(self.procs)}.log", "w")
        self.logs.append(log)
        p = subprocess.Popen(
            [str(BIN / "dask"), *args],
            cwd=self.folder,
            env={**self.env, **(extra_env or {})},
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.procs.append(p)
        return p

    def scheduler(self) -> str:
        sched_file = self.folder / "scheduler.json"
        self._start(
            "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
            "--scheduler-file", str(sched_file),
        )  # fmt: skip
        wait_for(
            lambda: sched_file.exists() and sched_file.read_text().strip(), 60, "the scheduler"
        )
        self.address = json.loads(sched_file.read_text())["address"]
        return self.address

    def worker(self, *args: str, extra_env=None) -> subprocess.Popen:
        return self._start(
            "worker", self.address, "--no-dashboard", "--death-timeout", "60", *args,
            extra_env=extra_env,
        )  # fmt: skip

    def n_workers(self) -> int:
        from distributed import Client

        with Client(self.address, timeout="20s") as c:
            return len(c.scheduler_info(n_workers=-1)["workers"])

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            p.wait(timeout=30)
        for log in self.logs:
            log.close()


#: run on a worker: the test modules it has imported, ``tests`` and ``tests.*`` (the suite is a
#: package) and bare ``test_*`` (a test file run on its own); a builtin and a string travel
#: by reference, so asking imports nothing
ASK_TEST_MODULES = (
    "sorted(m for m in __import__('sys').modules"
    " if m == 'tests' or m.startswith(('tests.', 'test_')))"
)


def sweep_on_fresh_workers(cfg, store: Path, name: str):
    """``run_sweep`` of ``cfg`` into ``store`` on a LocalCluster of its own (two fresh
    one-thread worker processes). Returns (its report, {worker: the test modules it
    imported}): records registered in a test file must reach the workers by value."""
    from distributed import Client, LocalCluster

    from sweep.engine.execute import run_sweep

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0"
        ) as cluster,
        Client(cluster) as client,
    ):
        report = run_sweep(cfg, store, quiet=True, name=name, client=client)
        imported = client.run(eval, ASK_TEST_MODULES)
    return report, imported
