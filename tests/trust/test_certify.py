"""`sweep certify`: a converged setting certifies >= 99 % of the interior cells; a deliberately
coarse step reports exactly the cells that flip (checked against independent recomputations);
the `certified` annotation (CF flags, missing where not checked) and a seeded fraction; the
store still resumes afterwards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep.config import load_config
from sweep.engine.batch import evaluate_points
from sweep.engine.execute import run_sweep
from sweep.engine.status import status_text
from sweep.trust.certify import run_certify, summary
from tests._cli import sweep as sweep_cli
from tests._configs import small_sweep

CONFIG = small_sweep(
    t_end=6.0,
    chunk_points=48,
    grid={
        "E0": "[10.0, 20.0, 30.0]",
        "P0": "[-0.5, 0.0, 0.5]",
        "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 8, endpoint = false}",
        "i0": "[0.2, 0.35]",
        "eta": "0.2",
    },
)
#: a step 100 times the default: RK4 at 1/7 of the pendulum period (Omega = 9.4 rad/s)
COARSE = ["integrator.dt=0.1"]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("certify")
    (d / "c.toml").write_text(CONFIG)
    return d


def _points(cfg):
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    return coords, {k: m.reshape(-1) for k, m in zip(coords, mesh, strict=True)}


@pytest.fixture(scope="module")
def converged(work, client):
    cfg = load_config(work / "c.toml")
    store = work / "converged.zarr"
    run_sweep(cfg, store, client=client, quiet=True)
    return store, run_certify(store, client=client)


def test_converged_setting_is_certified_away_from_boundaries(work, client, converged):
    cfg = load_config(work / "c.toml")
    store, report = converged
    assert report.checked == 144
    assert report.agreement("interior") >= 0.99, report.agreement("interior")
    assert report.agreement() >= 0.99
    assert (~report.boundary).sum() >= 50 and report.boundary.sum() >= 10
    ds = xr.open_zarr(store)
    c = ds["certified"]
    assert c.attrs["flag_values"] == [0, 1] and c.attrs["flag_meanings"] == "flipped unchanged"
    assert "dt = 0.0005 s" in c.attrs["checks"] and "friction_eps = 0.0005" in c.attrs["checks"]
    assert int(c.notnull().sum()) == 144
    assert float(ds["t_reach_shift"].max()) < 0.01  # s: t_reach converged to well below a step
    # the annotations are no part of the run's layout: the store still resumes (nothing to do)
    again = run_sweep(cfg, store, client=client, quiet=True)
    assert again.chunks_computed == 0
    assert "certified        " in status_text(store)


def test_a_damaged_annotation_is_reported_and_repaired_without_touching_the_results(
    work, converged, tmp_path
):
    """`certified` is committed chunk by chunk with checksums: a truncated chunk of it is
    named by `sweep status --verify` (exit 1); `sweep repair` deletes it (those points read
    as not checked) and computes nothing; every other value of the store stays."""
    import shutil

    from sweep.store import Grid, chunk_file

    store = tmp_path / "annotated.zarr"
    shutil.copytree(converged[0], store)
    grid = Grid.from_config(load_config(work / "c.toml"))
    before = xr.open_zarr(store, mask_and_scale=False).load()
    f = chunk_file(store, "certified", grid.block_index(1))
    f.write_bytes(f.read_bytes()[:-3])
    r = sweep_cli("status", store, "--verify", cwd=work)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "chunk 1 (" in r.stdout and "annotation certified: unreadable" in r.stdout, r.stdout
    r = sweep_cli("repair", store, cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 damaged chunks recomputed" in r.stdout and "nothing to do" in r.stdout, r.stdout
    r = sweep_cli("status", store, "--verify", cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    after = xr.open_zarr(store, mask_and_scale=False).load()
    region = grid.region(1)
    for name in before.data_vars:
        want = before[name].values.copy()
        if name == "certified":
            want[region] = 255  # not checked any more
        np.testing.assert_array_equal(after[name].values, want, err_msg=name)


@pytest.fixture(scope="module")
def coarse(work, client) -> Path:
    store = work / "coarse.zarr"
    run_sweep(load_config(work / "c.toml", COARSE), store, client=client, quiet=True)
    return store


def test_coarse_step_reports_the_cells_that_flip(work, client, coarse):
    cfg = load_config(work / "c.toml", COARSE)
    report = run_certify(coarse, client=client)
    # the truth, computed here independently of certify: success at dt and at dt/2
    coords, pts = _points(cfg)
    base = evaluate_points(cfg, pts)["success"]
    half = evaluate_points(load_config(work / "c.toml", ["integrator.dt=0.05"]), pts)["success"]
    expected = np.flatnonzero(base != half)
    assert expected.size >= 5
    np.testing.assert_array_equal(np.flatnonzero(report.flipped["dt/2"]), expected)
    flipped = report.index[~report.certified]
    assert set(expected) <= set(flipped)
    c = xr.open_zarr(coarse)["certified"].values.reshape(-1)
    np.testing.assert_array_equal(np.flatnonzero(c == 0), flipped)
    text = summary(report, list(coords), coords)
    assert f"cells that flip ({flipped.size})" in text
    assert text.count("with dt/2") == expected.size
    assert "dt/2 " + str(expected.size) in text


def test_cli_certifies_a_seeded_fraction(work, coarse, client):
    r = sweep_cli("certify", coarse, "--fraction", "0.25", "--seed", "3", cwd=work, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "36 points recomputed" in r.stdout and "interior cells" in r.stdout
    c = xr.open_zarr(coarse)["certified"]
    assert c.attrs["fraction"] == 0.25 and c.attrs["seed"] == 3
    picked = np.flatnonzero(c.notnull().values.reshape(-1))
    assert picked.size == 36
    # the same seed picks the same points (here in process, on other workers)
    report = run_certify(coarse, fraction=0.25, seed=3, client=client)
    np.testing.assert_array_equal(report.index, picked)
    other = run_certify(coarse, fraction=0.25, seed=4, client=client)
    assert not np.array_equal(other.index, picked)


def test_cli_refuses_bad_input(work, coarse):
    r = sweep_cli("certify", coarse, "--fraction", "0", cwd=work)
    assert r.returncode == 2 and "allowed 0 < F <= 1" in r.stderr
    r = sweep_cli("certify", work / "nothing.zarr", cwd=work)
    assert r.returncode == 2 and "does not exist" in r.stderr
    assert r.stderr.strip().count("\n") == 0


def test_certify_killed_between_checkpoints_resumes_to_the_undisturbed_annotation(
    work, client, converged, tmp_path
):
    """SIGKILL of `sweep certify --checkpoint-s 0` (one worker: two rounds of 96 points, each
    batch held 1 s by the fault preload) once its first round is installed, marked
    complete = false; the same command keeps those points, computes the others, and the
    annotation equals an undisturbed certification's, value for value."""
    import json
    import shutil

    from tests._cli import FAULTS, env, sigkill_when, start_sweep

    store, _ = converged  # certified whole already: that earlier annotation is replaced
    killed, undisturbed = tmp_path / "killed.zarr", tmp_path / "undisturbed.zarr"
    shutil.copytree(store, killed)
    shutil.copytree(store, undisturbed)
    run_certify(undisturbed, client=client)

    def partial() -> bool:
        meta = killed / "certified" / "zarr.json"
        try:
            return json.loads(meta.read_text())["attributes"].get("complete") is False
        except (OSError, ValueError, KeyError):
            return False

    marks = tmp_path / "marks"
    marks.mkdir()
    slow = env(
        MAGPEND_TEST_FAULTS=json.dumps({"marks": str(marks), "batch_delay_s": 1.0}),
        DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
    )
    args = ("certify", killed, "--checkpoint-s", "0", "--workers", "1")
    proc = start_sweep(*args, cwd=work, log=tmp_path / "killed.log", extra_env=slow)
    sigkill_when(proc, partial, 240, "the first round's annotation")
    left = xr.open_zarr(killed, mask_and_scale=False)["certified"].values
    assert 0 < int((left != 255).sum()) < left.size, "the kill did not land between rounds"
    r = sweep_cli("status", killed, cwd=work)
    assert "interrupted: the same command finishes it" in r.stdout, r.stdout

    r = sweep_cli("certify", killed, "--workers", "1", cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"resumed: {int((left != 255).sum()):,} of the points" in r.stdout, r.stdout
    a = xr.open_zarr(killed, mask_and_scale=False)
    b = xr.open_zarr(undisturbed, mask_and_scale=False)
    for name in ("certified", "t_reach_shift"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert a["certified"].attrs["complete"] is True
