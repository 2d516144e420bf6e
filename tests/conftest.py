"""Shared fixtures: the process setup of an entry point (kernels.configure_jax: float64 and
the CPU's XLA flags), the Table 2 parameter sets and a two-worker LocalCluster client per
test module.

The sweep workers' persistent compilation cache goes to a temporary directory of this test
session (shared by every sweep the tests start, removed at exit), never to the user's cache.
"""

import atexit
import os
import shutil
import tempfile

import pytest

import kernels as K

if "MAGPEND_SWEEP_JAX_CACHE" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="magpend-test-jax-cache-")
    os.environ["MAGPEND_SWEEP_JAX_CACHE"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)

K.configure_jax()  # before JAX is imported: XLA reads its flags when its backend starts

import jax  # noqa: E402

jax.config.update("jax_numpy_dtype_promotion", "standard")


@pytest.fixture(scope="session")
def small():
    return K.model_params(K.PRESETS["small"], 1e-3)


@pytest.fixture(scope="session")
def large():
    return K.model_params(K.PRESETS["large"], 1e-3)


@pytest.fixture(scope="module")
def client():
    """A Client of a LocalCluster of 2 one-thread worker processes (one per test module)."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                     dashboard_address="127.0.0.1:0") as cluster,
        Client(cluster) as c,
    ):  # fmt: skip
        yield c


@pytest.hookimpl(trylast=True)  # after -m and -k have deselected
def pytest_collection_modifyitems(session, config, items):
    """The real-Slurm walltime test (tests/cluster) runs last, and its sweep (about 3 minutes
    that mostly wait on a walltime) starts now in the background, so the suite goes on
    meanwhile; the run is killed at the end of the session if the test did not end it."""
    from tests.cluster._slurm import BACKGROUND, WALLTIME_TEST, slurm_answers, start_walltime_run

    last = [item for item in items if item.name == WALLTIME_TEST]
    if not last or config.option.collectonly or not slurm_answers():
        return
    items[:] = [item for item in items if item.name != WALLTIME_TEST] + last
    start_walltime_run()

    def stop() -> None:
        proc = BACKGROUND.get("proc")
        if proc is not None and proc.poll() is None:
            import signal
            import subprocess

            os.killpg(proc.pid, signal.SIGTERM)  # the run cancels its jobs as it stops
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        shutil.rmtree(BACKGROUND.get("folder", ""), ignore_errors=True)

    config.add_cleanup(stop)
