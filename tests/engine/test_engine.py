"""The sweep engine end to end: store schema, invariance, resume after SIGKILL, a real Dask
cluster, and the refusals (another config, a store in use) that must leave the store as it was.

One small grid (360 points, t_end = 3 s) is computed once as the reference; every other path
(1 worker, other chunks, killed and resumed, external scheduler) must reproduce it exactly.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep import cli
from sweep.config import core_dims, dim_attrs, load_config
from sweep.engine.batch import evaluate_points
from sweep.engine.execute import run_sweep
from sweep.engine.status import status_text
from sweep.store import LOCK_NAME, Grid, read_done, variables
from tests._cli import DaskProcesses, snapshot
from tests._cli import env as _env
from tests._cli import sweep as sweep_cli
from tests._configs import CONFIG, N_CHUNKS, N_POINTS
from tests._contract import Case, StoreContract

REPO = Path(__file__).resolve().parents[2]


def data_of(store: Path) -> dict[str, np.ndarray]:
    ds = xr.open_zarr(store, mask_and_scale=False)  # the stored values themselves
    return {v: ds[v].values for v in variables()}


def assert_same_data(a: Path, b: Path) -> None:
    da, db = data_of(a), data_of(b)
    for v in variables():
        np.testing.assert_array_equal(da[v], db[v], err_msg=v, strict=True)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("engine")
    (d / "small.toml").write_text(CONFIG)
    return d


@pytest.fixture(scope="module")
def cfg(work):
    return load_config(work / "small.toml")


@pytest.fixture(scope="module")
def reference(work, cfg) -> Path:
    """The uninterrupted run: 2 local workers, in process."""
    store = work / "reference.zarr"
    report = run_sweep(cfg, store, workers=2, quiet=True, name="small.toml")
    assert report.chunks_computed == N_CHUNKS
    assert report.points_computed == N_POINTS
    return store


# -- schema and values ------------------------------------------------------------------------


def test_round_trip_schema_and_values(reference, cfg):
    ds = xr.open_zarr(reference)
    dims = core_dims(cfg.control.law)  # the law's gains (i0, eta) follow the initial state
    assert tuple(ds.dims) == dims == ("E0", "P0", "Delta0", "i0", "eta")
    for v in variables():
        assert ds[v].dims == dims, v
        assert "units" in ds[v].attrs and "long_name" in ds[v].attrs, v
    assert set(ds.data_vars) == {*K.METRICS, "done"}
    coords = cfg.grid_coords()
    for d in dims:
        assert ds[d].dtype == np.float64
        np.testing.assert_array_equal(ds[d].values, coords[d])
        assert (ds[d].attrs["units"], ds[d].attrs["long_name"]) == dim_attrs()[d]
    assert ds.status.attrs["flag_values"] == [int(s) for s in K.STATUS_MEANINGS]
    assert ds.status.attrs["flag_meanings"].split() == list(K.STATUS_MEANINGS.values())
    raw = xr.open_zarr(reference, mask_and_scale=False)
    for v in ("success", "held", "done", "status"):
        assert raw[v].dtype == np.uint8, v
    # the flags declare a _FillValue (what a point not computed yet holds): xarray decodes
    # them to float with NaN there; done declares none and stays uint8
    for v in ("success", "held", "status"):
        assert raw[v].attrs["_FillValue"] == 255 and ds[v].dtype.kind == "f", v
    assert ds.done.dtype == np.uint8 and "_FillValue" not in raw.done.attrs
    # held: 0/1 where the target share was reached, missing (NaN) where it never was
    held, reached = ds.held.values, np.isfinite(ds.t_reach.values)
    assert np.isnan(held[~reached]).all() and set(np.unique(held[reached])) <= {0.0, 1.0}
    assert (~reached).any() and reached.any()
    ok = ds.status.values == 0
    np.testing.assert_array_equal(held[reached & ok], ds.success.values[reached & ok])
    a = ds.attrs
    assert a["config_sha256"] == cfg.fingerprint()
    assert load_config_text(a["config"]).fingerprint() == cfg.fingerprint()
    for key in ("software_version", "title", "source", "history", "Conventions"):
        assert isinstance(a[key], str) and a[key], key
    assert (a["model"], a["control_law"]) == ("full", "feedback_decay")
    assert (a["dt"], a["t_end"], a["precision"]) == (1e-3, 3.0, "float64")
    assert np.all(ds.done.values == 1)

    # the values are those of a direct evaluate_points call on all points in one batch
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    points = {d: m.reshape(-1) for d, m in zip(coords, mesh, strict=True)}
    direct = evaluate_points(cfg, points)
    shape = tuple(len(v) for v in coords.values())
    raw = xr.open_zarr(reference, mask_and_scale=False)
    for name, m in K.METRICS.items():
        want = np.asarray(direct[name]).astype(m.dtype).reshape(shape)
        np.testing.assert_array_equal(raw[name].values, want, err_msg=name, strict=True)
    assert 0 < ds.success.values.mean() < 1  # a map with both labels

    # labeled data that .plot() understands
    import matplotlib

    matplotlib.use("Agg")
    art = ds.success.sel(i0=0.35, eta=0.2, P0=0.0).plot(x="E0", y="Delta0")
    assert art.axes.get_xlabel().startswith("initial excitation")
    matplotlib.pyplot.close("all")


def load_config_text(text: str):
    import tomllib

    from sweep.config import config_from_dict

    return config_from_dict(tomllib.loads(text))


# -- invariance -------------------------------------------------------------------------------


def test_one_worker_and_other_chunks_give_identical_data(work, cfg, reference):
    one = work / "one_worker.zarr"
    report = run_sweep(cfg, one, workers=1, quiet=True)
    assert report.chunks_computed == N_CHUNKS
    assert_same_data(reference, one)

    other = work / "chunks40.zarr"
    r = sweep_cli(
        "run", "small.toml", "-o", other.name, "--set", "run.chunk_points=40", "-q", cwd=work
    )
    assert r.returncode == 0, r.stderr
    assert xr.open_zarr(other).done.encoding["chunks"] == (1, 1, 10, 2, 2)
    assert_same_data(reference, other)


def test_status_reports_progress_and_success_table(reference):
    text = status_text(reference)
    assert f"{N_POINTS:,} / {N_POINTS:,} done" in text
    assert f"{N_CHUNKS} / {N_CHUNKS} done" in text
    assert "feedback_decay" in text and "config_sha256" in text
    assert "success by (i0, eta)" in text
    succ = xr.open_zarr(reference).success.values
    assert f"success          {100 * succ.mean():.1f} %" in text
    # the (i0, eta) table: one row per i0, one column per eta
    row = next(line for line in text.splitlines() if line.startswith("0.35 "))
    want = 100 * succ[:, :, :, 1, 0].mean()
    assert f"{want:.1f}" == row.split()[1]


# -- resume after SIGKILL ---------------------------------------------------------------------


def _chunks_done(store: Path, grid: Grid) -> int:
    try:
        done = read_done(store)
    except Exception:  # the template is not there yet
        return 0
    return sum(bool(np.all(done[r] == 1)) for _, r in grid.iter_regions())


READY_RUNNER = """
import sys
from sweep import cli  # everything imported before the signal
from sweep.engine import execute
print("ready", flush=True)
sys.stdin.readline()
sys.exit(cli.main(sys.argv[1:]))
"""


class TestSweepContract(StoreContract):
    """The store contract (tests/_contract.py) for `sweep run`, with the checks of a sweep:
    a second run on the store in use is refused; what the half-done store reads is honest;
    the resume computes exactly the chunks not done."""

    @pytest.fixture
    def case(self, work, reference) -> Case:
        return Case(work, ("run", "small.toml"), reference, N_CHUNKS)

    @pytest.fixture(autouse=True)
    def _grid(self, cfg, reference):
        self.grid = Grid.from_config(cfg)
        self.reference = reference

    def while_running(self, case, store, proc):
        # a second `sweep run` of the same store, imported and waiting: it runs on "go"
        second = subprocess.Popen(
            [sys.executable, "-c", READY_RUNNER, "run", "small.toml", "-o", str(store)],
            cwd=case.folder,
            env=_env(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert second.stdout.readline().strip() == "ready"
            _, err = second.communicate("go\n", timeout=60)
        finally:
            if second.poll() is None:
                second.kill()
                second.wait(timeout=30)
        assert proc.poll() is None, "the first run ended before the second one tried"
        assert second.returncode == 2, err
        assert "in use by another" in err and len(err.strip().splitlines()) == 1, err

    def check_partial(self, case, store, committed):
        super().check_partial(case, store, committed)
        self.n_before = _chunks_done(store, self.grid)
        assert 2 <= self.n_before < N_CHUNKS, f"{self.n_before} chunks done at the kill"
        _check_missing_values(store, self.reference)
        assert f"{self.n_before} / {N_CHUNKS} done" in status_text(store)

    def check_resume(self, case, stdout, committed):
        m = re.search(r"\((\d+) already done\); computing (\d+) chunks", stdout)
        assert m, stdout
        # a task killed between renaming its data files and its done block left a chunk whose
        # data are complete: the resume rebuilds that done block instead of recomputing it
        rebuilt = len(re.findall(r"done block missing; the data prove it computed", stdout))
        n_before = self.n_before
        assert (int(m[1]), int(m[2])) == (n_before + rebuilt, N_CHUNKS - n_before - rebuilt)
        assert rebuilt <= 1, stdout  # one worker: at most one commit in flight
        n_computed = len(re.findall(r"^chunk \d+ done", stdout, re.M))
        assert n_computed == N_CHUNKS - n_before - rebuilt


def _check_missing_values(partial: Path, reference: Path) -> None:
    """Issue 8 item 4: in a half-done store what xarray reads is honest. Points not computed
    read as missing (NaN) in every metric, success and status included, so a mean over the
    store is the mean over computed points; ``done`` stays 0/1. A chunk killed between its
    data and its done block may hold some of its (correct) values with done = 0."""
    ds, ref = xr.open_zarr(partial), xr.open_zarr(reference)
    done = ds.done.values == 1
    assert ds.done.dtype == np.uint8 and done.any() and not done.all()
    for name in K.METRICS:
        v, want = ds[name].values, ref[name].values
        np.testing.assert_array_equal(v[done], want[done], err_msg=name)
        lost = ~done & ~np.isnan(v)  # written by the killed chunk before its done block
        np.testing.assert_array_equal(v[lost], want[lost], err_msg=name)
    missing = ds.success.isnull().values
    assert missing.any() and not missing[done].any()
    assert not ds.status.isnull().values[done].any()
    # the mean is over computed points only: with not-computed points read as 0 it would be
    # smaller by the share of missing points
    assert float(ds.success.mean()) == pytest.approx(ref.success.values[~missing].mean())
    assert float(ds.success.where(ds.done == 1).mean()) == pytest.approx(
        ref.success.values[done].mean()
    )


# -- refusals ---------------------------------------------------------------------------------


def test_other_config_is_refused_and_nothing_changes(work, reference, capsys):
    store = work / "mismatch.zarr"
    shutil.copytree(reference, store)
    before = snapshot(store)
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store), "--set", "control.i0=0.3"])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "config_sha256" in err and "--overwrite" in err
    assert "differs in control.i0: 0.35 -> 0.3" in err, err
    assert snapshot(store) == before

    # --overwrite replaces it with the new config's store
    small = ["--set", "grid.E0=[16.0]", "--set", "grid.P0=[0.0]"]
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store), "--overwrite", "-q", *small])
    assert rc == 0, capsys.readouterr().err
    ds = xr.open_zarr(store)
    assert ds.attrs["config_sha256"] == load_config(work / "small.toml", small[1::2]).fingerprint()
    assert ds.success.shape == (1, 1, 10, 2, 2) and np.all(ds.done.values == 1)
    np.testing.assert_array_equal(
        ds.success.values, xr.open_zarr(reference).success.sel(E0=[16.0], P0=[0.0]).values
    )


def test_store_in_use_is_refused_and_no_stale_lock_after_sigkill(work, reference, capsys):
    store = work / "busy.zarr"
    shutil.copytree(reference, store)
    before = snapshot(store)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from sweep.store import StoreLock; "
            "StoreLock(sys.argv[1]).acquire(); print('locked', flush=True); time.sleep(600)",
            str(store),
        ],
        env=_env(),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        rc = cli.main(["run", str(work / "small.toml"), "-o", str(store)])
        err = capsys.readouterr().err
        assert rc == 2 and "in use by another" in err, err
        assert snapshot(store) == before
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    # the kernel dropped the lock with its holder: a run proceeds (nothing to do here)
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store)])
    out = capsys.readouterr().out
    assert rc == 0 and "nothing to do" in out
    assert snapshot(store) == before
    assert (store / LOCK_NAME).exists()


def test_bad_input_creates_nothing(work, capsys):
    store = work / "never.zarr"
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store), "--set", "grid.P0=[2.0]"])
    assert rc == 2 and "P0" in capsys.readouterr().err
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store), "--workers", "0"])
    assert rc == 2 and "--workers" in capsys.readouterr().err
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store), "--scheduler", "not an addr"])
    assert rc == 2 and "--scheduler" in capsys.readouterr().err
    assert not store.exists()
    foreign = work / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(foreign), "--overwrite"])
    assert rc == 2 and "not a sweep store" in capsys.readouterr().err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    rc = cli.main(["status", str(store)])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


# -- worker setup: compile cache and core pinning ---------------------------------------------


def test_compile_cache_cold_warm_and_off_give_identical_data(work, cfg, reference, monkeypatch):
    cache = work / "jax_cache"
    monkeypatch.setenv("MAGPEND_SWEEP_JAX_CACHE", str(cache))  # spawned workers inherit it
    cold, warm, off = (work / f"cache_{tag}.zarr" for tag in ("cold", "warm", "off"))
    run_sweep(cfg, cold, workers=2, quiet=True)
    entries = sorted(p.name for p in cache.iterdir())
    assert any(name.startswith("jit__advance") for name in entries), entries
    run_sweep(cfg, warm, workers=2, quiet=True)
    assert sorted(p.name for p in cache.iterdir()) == entries  # all loaded, nothing new
    monkeypatch.setenv("MAGPEND_SWEEP_JAX_CACHE", "off")
    run_sweep(cfg, off, workers=2, quiet=True)
    for store in (cold, warm, off):
        assert_same_data(reference, store)


def test_one_compiled_program_serves_every_config_of_a_model_and_law():
    """Rig, friction width, thresholds and grid values are runtime arguments: chunks of other
    configs of the same model and law (and chunk size and step: dt is a constant of the
    compiled loop, as metric records see it) trace to the programs already compiled, so a
    persistent cache filled by one config serves the next."""
    from kernels import _integrate as I

    def chunk(**model_and_success):
        base = {
            "model": {"magnets": "small", "friction_eps": 1e-3},
            "control": {"law": "feedback"},
            "integrator": {"t_end": 0.6},
            "success": {},
            "grid": {"E0": [10.0, 30.0], "P0": [-0.5, 0.4], "Delta0": 2.0, "i0": [0.1, 0.3]},
        }
        for k, v in model_and_success.items():
            base[k] = {**base[k], **v}
        from sweep.config import config_from_dict

        cfg = config_from_dict(base)
        evaluate_points(cfg, Grid.from_config(cfg).points(0), pad_to=64)

    chunk()
    counts = (I._init._cache_size(), I._advance._cache_size(), I._take_lanes._cache_size())
    chunk(model={"magnets": "large", "friction_eps": 5e-4})
    chunk(success={"s_reach": 0.8, "s_hold": 0.4, "e_floor": 0.05})
    chunk(grid={"E0": [5.0, 6.0], "P0": [0.1, 0.2], "Delta0": 1.0, "i0": [0.05, 0.5]})
    assert (I._init._cache_size(), I._advance._cache_size(), I._take_lanes._cache_size()) == counts


def test_pin_process_pins_every_thread_including_xla_s(tmp_path):
    if not hasattr(os, "sched_setaffinity"):
        pytest.skip("no sched_setaffinity on this platform")
    core = max(os.sched_getaffinity(0))
    code = (
        "import os, threading\n"
        "from sweep.engine.workers import pin_process\n"
        "threading.Thread(target=lambda: None).start()\n"  # a thread started before pinning
        f"assert pin_process({core})\n"
        "import jax.numpy as jnp\n"
        "float(jnp.sum(jnp.arange(1e6)))\n"  # starts the CPU backend and its thread pool
        "tids = os.listdir('/proc/self/task')\n"
        "print(len(tids), sorted({tuple(os.sched_getaffinity(int(t))) for t in tids}))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], env=_env(), capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    n_threads, affinities = r.stdout.split(" ", 1)
    assert int(n_threads) > 1
    assert affinities.strip() == str([(core,)])


def test_local_workers_get_one_core_each():
    from distributed import Client, LocalCluster

    from sweep.engine.worker_plugin import setup_workers
    from sweep.engine.workers import local_cores

    usable = sorted(os.sched_getaffinity(0))
    assert local_cores(len(usable) + 1) is None  # oversubscribed: the OS spreads them
    assert local_cores(1) == usable[:1]
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        setup_workers(client, pin=True)
        got = client.run(lambda: sorted(os.sched_getaffinity(0)))
    if len(usable) >= 2:
        assert sorted(tuple(v) for v in got.values()) == [(usable[0],), (usable[1],)]
    else:  # one core: nothing pinned
        assert all(v == usable for v in got.values())


# -- an external Dask cluster -----------------------------------------------------------------


@pytest.fixture
def dask_cluster(tmp_path):
    """`dask scheduler` and two `dask worker` processes (1 thread each), killed afterwards."""
    dask = DaskProcesses(tmp_path)
    try:
        address = dask.scheduler()
        for _ in range(2):
            dask.worker("--nthreads", "1")
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        dask.close()


def test_external_scheduler_gives_the_same_data(work, reference, dask_cluster):
    store = work / "cluster.zarr"
    r = sweep_cli("run", "small.toml", "-o", store.name, "--scheduler", dask_cluster, cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"computing {N_CHUNKS} chunks" in r.stdout, r.stdout
    assert "on 2 workers" in r.stdout, r.stdout
    assert "xarray.open_zarr" in r.stdout, r.stdout
    assert_same_data(reference, store)


def test_default_job_is_a_realistic_closed_loop_map():
    cfg = load_config(REPO / "configs" / "default.toml")
    grid = Grid.from_config(cfg)
    assert grid.size >= 50_000
    assert (cfg.model.kind, cfg.model.magnets, cfg.control.law) == (
        "full",
        "small",
        "feedback_decay",
    )
    assert all(n > 1 for n in grid.shape), grid.shape  # every core dimension is swept
    assert grid.capacity <= cfg.run.chunk_points and cfg.run.workers == 2
