"""Issue 8, items 7, 8 and 9 through the real CLI on one small sweep store.

- 7: `sweep simulate --point` and `--from-store --index` simulate one grid point with the
  gains of that point (the metrics equal the store's, value for value); the title states
  the initial state and the gains; `-o x.txt` is refused, an existing output is kept
  without --overwrite.
- 8: a grid smaller than chunk_points is split so both workers get a chunk; a store keeps
  its layout when resumed with another number of workers.
- 9: the store's history holds the full command line with its --set overrides and the config
  path relative to the working directory; JAX/jaxlib versions and the git commit.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from importlib.metadata import version

import matplotlib.image
import numpy as np
import pytest
import xarray as xr

from sweep.config import load_config
from sweep.engine.execute import run_sweep as engine_run
from sweep.store import Grid, open_group, variables
from sweep.views.point import store_point
from tests._cli import REPO, tree
from tests._cli import sweep as run_sweep

SMALL = """\
[model]
kind = "full"
[control]
law = "feedback_decay"
[integrator]
t_end = 1.0
[grid]
E0 = [10.0, 20.0]
P0 = 0.0
Delta0 = [0.0, 1.0, 2.0, 3.0, 4.0]
i0 = [0.1, 0.35]
eta = [0.2, 1.0]
"""
SET = ("--set", "integrator.t_end=2.0")
#: 40 points, chunk_points 4096: one chunk alone; two workers get (1, 1, 5, 2, 2) each
CHUNKS = (1, 1, 5, 2, 2)
RUN_ARGS = ("-q", "--workers", "2")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A working folder with cfgs/small.toml and the store out/small.zarr made by `sweep run`
    given absolute paths (the record must still name them relative to the folder)."""
    d = tmp_path_factory.mktemp("points")
    (d / "cfgs").mkdir()
    (d / "cfgs" / "small.toml").write_text(SMALL)
    cfg, store = d / "cfgs" / "small.toml", d / "out" / "small.zarr"
    proc = run_sweep("run", cfg, *SET, "-o", store, *RUN_ARGS, cwd=d, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return d


@pytest.fixture(scope="module")
def ds(work):
    return xr.open_zarr(work / "out" / "small.zarr")


# -- item 9: provenance ------------------------------------------------------------------------


def test_history_has_the_full_command_line_and_relative_paths(ds):
    want = "sweep run cfgs/small.toml --set integrator.t_end=2.0 -o out/small.zarr -q --workers 2"
    assert ds.attrs["command_line"] == want
    assert re.fullmatch(rf"\d{{4}}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00 created by `{want}`",
                        ds.attrs["history"])  # fmt: skip
    assert "integrator.t_end=2.0" in ds.attrs["history"]
    assert load_config(REPO / "configs" / "default.toml").integrator.t_end != 2.0  # a real --set


def test_versions_and_the_git_commit_are_recorded(ds):
    assert ds.attrs["jax_version"] == version("jax")
    assert ds.attrs["jaxlib_version"] == version("jaxlib")
    assert ds.attrs["software_version"] == version("magpend-sweep")
    if not (REPO / ".git").exists():
        assert "git_commit" not in ds.attrs
        return
    head = subprocess.run(["git", "-C", REPO, "rev-parse", "HEAD"], capture_output=True, text=True)
    assert ds.attrs["git_commit"] == head.stdout.strip()
    status = subprocess.run(
        ["git", "-C", REPO, "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
    )
    assert ds.attrs["git_modified"] == int(bool(status.stdout.strip()))


# -- item 8: small grids and layouts -----------------------------------------------------------


def test_a_grid_smaller_than_chunk_points_gives_both_workers_a_chunk(work, ds):
    assert ds.done.encoding["chunks"] == CHUNKS
    assert int(ds.done.sum()) == 40
    # in process, to see the workers: each of the two computed one of the two chunks
    cfg = load_config(work / "cfgs" / "small.toml", ["integrator.t_end=2.0"])
    report = engine_run(cfg, work / "inproc.zarr", workers=2, quiet=True)
    assert report.n_chunks == 2 and report.chunks_computed == 2
    assert len({s["worker"] for s in report.computed}) == 2
    a, b = (
        xr.open_zarr(p, mask_and_scale=False)
        for p in (work / "inproc.zarr", work / "out" / "small.zarr")
    )
    for v in variables():
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)


def test_a_resumed_store_keeps_its_own_layout(work, ds):
    """Made with 2 workers (2 chunks), resumed with 1: the run continues the store's layout
    (a layout for 1 worker would be one chunk, and the store would be refused)."""
    store = work / "resume.zarr"
    shutil.copytree(work / "out" / "small.zarr", store)
    g = open_group(store, mode="r+")
    coords = {d: np.asarray(g[d][...]) for d in ds.done.dims}
    region = Grid(coords, CHUNKS).region(1)
    for name in variables():  # chunk 1 as a run that never reached it leaves it
        arr = g[name]
        arr[region] = np.full(arr[region].shape, arr.fill_value, arr.dtype)
    assert int(np.asarray(g["done"][...]).sum()) == 20
    proc = run_sweep("run", "cfgs/small.toml", *SET, "-o", store, "-q", "--workers", "1", cwd=work)
    assert proc.returncode == 0, proc.stderr
    assert "(1 already done); computing 1 chunks" in proc.stdout
    back = xr.open_zarr(store, mask_and_scale=False)
    assert back.done.encoding["chunks"] == CHUNKS
    ref = xr.open_zarr(work / "out" / "small.zarr", mask_and_scale=False)
    for v in variables():
        np.testing.assert_array_equal(back[v].values, ref[v].values, err_msg=v)


# -- item 7: one point of a sweep --------------------------------------------------------------

#: the point E0 = 20, P0 = 0, Delta0 = 4, i0 = 0.1, eta = 1: positions (1, 0, 4, 0, 1)
POINT = "E0=20,P0=0,Delta0=4,i0=0.1,eta=1"
POS = {"E0": 1, "P0": 0, "Delta0": 4, "i0": 0, "eta": 1}


def _metrics(path):
    with xr.open_dataset(path, engine="scipy") as t:
        return {k: float(t[k]) for k in variables() if k != "done"}, dict(t.attrs)


def test_point_simulates_the_grid_point_with_its_gains(work, ds):
    proc = run_sweep(
        "simulate", "cfgs/small.toml", *SET, "--point", POINT, "-o", "p.nc", "--png", "p.png",
        cwd=work,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got, attrs = _metrics(work / "p.nc")
    stored = ds.isel(POS).load()
    for k, v in got.items():  # the sweep's own values at that point, exactly
        assert v == float(stored[k]) or (np.isnan(v) and np.isnan(float(stored[k]))), k
    assert got["i_peak"] <= 0.1 + 1e-12  # the point's i0 = 0.1, not control.i0 = 0.35
    assert (attrs["gain_i0"], attrs["gain_eta"], attrs["initial_Delta0"]) == (0.1, 1.0, 4.0)
    for part in ("E0 = 20 rad² s⁻²", "P0 = 0", "Delta0 = 4 rad", "i0 = 0.1 A", "eta = 1 s² rad⁻²"):
        assert part in attrs["title"], attrs["title"]
    assert attrs["command_line"].startswith("sweep simulate cfgs/small.toml --set")
    assert attrs["jax_version"] == version("jax") and "history" in attrs
    img = matplotlib.image.imread(work / "p.png")
    assert img[..., :3].std() > 0.05

    from sweep.views.history import time_history_figure

    with xr.open_dataset(work / "p.nc", engine="scipy") as t:
        title = time_history_figure(t)._suptitle.get_text()
    assert "E0 = 20 rad$^2$ s$^{-2}$" in title and "i0 = 0.1 A" in title
    assert "eta = 1 s$^2$ rad$^{-2}$" in title


def test_from_store_index_gives_the_stored_values(work, ds):
    flat = int(np.ravel_multi_index(tuple(POS.values()), ds.done.shape))
    pos = ",".join(f"{k}={v}" for k, v in POS.items() if ds.sizes[k] > 1)
    proc = run_sweep(
        "simulate", "--from-store", "out/small.zarr", "--index", pos,
        "-o", "pos.nc", "--png", "pos.png", cwd=work,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"store: point {flat} holds the same 12 metric values" in proc.stdout
    got, attrs = _metrics(work / "pos.nc")
    assert got == pytest.approx(_metrics(work / "p.nc")[0], nan_ok=True)
    assert (attrs["sweep_store"], attrs["sweep_index"]) == ("out/small.zarr", flat)
    # the point number names the same point
    _, by_number = store_point(work / "out" / "small.zarr", str(flat))
    _, by_position = store_point(work / "out" / "small.zarr", pos)
    assert by_number.values == by_position.values == {
        "E0": 20.0, "P0": 0.0, "Delta0": 4.0, "i0": 0.1, "eta": 1.0,
    }  # fmt: skip
    assert by_number.index == by_position.index == flat


def test_a_sweep_config_without_point_says_which_gains_it_uses(work):
    (work / "n.nc").write_bytes(b"an earlier output")
    # an existing output is kept without --overwrite (refused before anything is computed)
    proc = run_sweep("simulate", "cfgs/small.toml", "-o", "n.nc", "--png", "n.png", cwd=work)
    assert proc.returncode == 2 and "-o 'n.nc' exists; add --overwrite" in proc.stderr
    assert (work / "n.nc").read_bytes() == b"an earlier output" and not (work / "n.png").exists()
    proc = run_sweep(
        "simulate", "cfgs/small.toml", "-o", "n.nc", "--png", "n.png", "--overwrite", cwd=work
    )
    assert proc.returncode == 0, proc.stderr
    assert "note: the grid sweeps i0 (2 values), eta (2 values)" in proc.stdout
    assert "control.i0 = 0.35" in proc.stdout
    _, attrs = _metrics(work / "n.nc")  # replaced by the trajectory
    assert attrs["gain_i0"] == 0.35


@pytest.mark.parametrize(
    ("args", "parts"),
    [
        (("cfgs/small.toml", "-o", "x.txt"), ["-o 'x.txt'", ".nc, .zarr"]),
        (("cfgs/small.toml", "--point", "E0=20,P0=0,Delta0=4,i0=0.1"), ["lacks eta"]),
        (("cfgs/small.toml", "--point", "E0=20,ke=1"), ["ke is not a dimension"]),
        (("cfgs/small.toml", "--point", "E0=abc"), ["--point E0=abc"]),
        (("cfgs/small.toml", "--point", POINT.replace("P0=0", "P0=2")), ["--point", "P0"]),
        (("--from-store", "out/small.zarr", "--index", "40"), ["--index 40", "40 points"]),
        (("--from-store", "out/small.zarr", "--index", "E0=1"), ["lacks Delta0"]),
        (("--from-store", "out/small.zarr"), ["--index"]),
        (("cfgs/small.toml", "--from-store", "out/small.zarr", "--index", "0"), ["no CONFIG"]),
    ],
)
def test_bad_point_arguments_exit_2_and_write_nothing(work, args, parts):
    before = tree(work)
    proc = run_sweep("simulate", *args, cwd=work)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for part in parts:
        assert part in lines[0], lines[0]
    assert tree(work) == before
