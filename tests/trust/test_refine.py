"""`sweep refine`: a quadtree reaches the boundary of a uniform grid 2^K times finer (computed
here) within one fine cell everywhere, with at most a fifth of its evaluations; the refined
group in the store; the store still resumes; bad slices are refused."""

from __future__ import annotations

import re

import numpy as np
import pytest
import xarray as xr

from sweep.config import load_config
from sweep.engine.batch import evaluate_points
from sweep.engine.execute import run_sweep
from sweep.engine.status import status_text
from sweep.trust.refine import boundary_points, fine_axis, quadtree, run_refine
from tests._cli import sweep as sweep_cli

#: the averaged model over (E0, i0) at P0 = 0 (of two), Delta0 = 1 rad: one curved boundary, success
#: at small E0 or large i0 (checked on a 33 x 33 grid when the test was written)
CONFIG = """\
[model]
kind = "averaged"
magnets = "small"

[control]
law = "feedback"

[integrator]
t_end = 20.0

[grid]
E0 = {start = 5.0, stop = 40.0, num = 9}
P0 = [0.0, 0.3]
Delta0 = 1.0
i0 = {start = 0.0, stop = 0.4, num = 9}

[run]
chunk_points = 81
"""
LEVELS = 3


@pytest.fixture(scope="module")
def refined(tmp_path_factory):
    from distributed import Client, LocalCluster

    work = tmp_path_factory.mktemp("refine")
    (work / "r.toml").write_text(CONFIG)
    cfg = load_config(work / "r.toml")
    store = work / "r.zarr"
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                     dashboard_address="127.0.0.1:0") as cluster,
        Client(cluster) as client,
    ):  # fmt: skip
        run_sweep(cfg, store, client=client, quiet=True)
        report = run_refine(store, "E0", "i0", levels=LEVELS, sel=["P0=0"], client=client)
    return work, cfg, store, report


def _uniform_fine(cfg, fx, fy):
    X, Y = np.meshgrid(fx, fy, indexing="ij")
    n = X.size
    pts = {"E0": X.ravel(), "i0": Y.ravel(), "P0": np.zeros(n), "Delta0": np.ones(n),
           "eta": np.full(n, 0.2)}  # fmt: skip
    return evaluate_points(cfg, pts)["success"].reshape(X.shape).astype(np.uint8)


def test_refined_boundary_is_within_one_fine_cell_of_the_uniform_grid(refined):
    from scipy.spatial import cKDTree

    _, cfg, store, report = refined
    ds = xr.open_zarr(store, group="refine/E0-i0/P0=0").load()
    fx, fy = ds["E0"].values, ds["i0"].values
    assert (len(fx), len(fy)) == (8 * 2**LEVELS + 1,) * 2
    np.testing.assert_allclose(fx[:: 2**LEVELS], np.linspace(5.0, 40.0, 9))
    fine = _uniform_fine(cfg, fx, fy)
    evaluated = ds["evaluated"].values.astype(bool)
    lab = ds["success"].values
    # the refined points are the uniform grid's own values
    np.testing.assert_array_equal(lab[evaluated], fine[evaluated])
    # the boundary: every fine-grid boundary point within one fine cell of a refined one, and
    # back (lattice units)
    truth = boundary_points(fine, np.ones_like(evaluated))
    bx = np.interp(ds["boundary_x"].values, fx, np.arange(len(fx)))
    by = np.interp(ds["boundary_y"].values, fy, np.arange(len(fy)))
    ours = np.stack([bx, by], axis=1)
    assert len(truth) > 50
    assert cKDTree(ours).query(truth)[0].max() <= 1.0
    assert cKDTree(truth).query(ours)[0].max() <= 1.0
    # the budget: a fifth of the uniform fine grid, the store's coarse points included
    n_fine = fine.size
    assert report.total == report.coarse_points + report.evaluations
    assert report.total == int(evaluated.sum())
    assert report.total <= n_fine / 5, (report.total, n_fine)
    assert ds.attrs["evaluations_total"] == report.total
    assert ds.attrs["uniform_fine_points"] == n_fine


def test_store_keeps_resuming_and_status_names_the_refinement(refined):
    _, cfg, store, _ = refined
    again = run_sweep(cfg, store, workers=1, quiet=True)
    assert again.chunks_computed == 0
    assert "refine/E0-i0/P0=0: 3 levels" in status_text(store)


def test_quadtree_fills_only_uniform_cells():
    # a disc on a 5 x 5 coarse grid: the quadtree evaluates far less than the 33 x 33 lattice
    # and its labels equal the disc's everywhere
    m = 2**3
    fx = fine_axis(np.linspace(-1, 1, 5), 3)
    X, Y = np.meshgrid(fx, fx, indexing="ij")
    disc = ((X - 0.1) ** 2 + (Y + 0.05) ** 2 < 0.45).astype(np.uint8)
    calls = []

    def evaluate(ix, iy):
        calls.append(len(ix))
        return disc[ix, iy]

    lab, evaluated, rounds = quadtree(disc[::m, ::m], 3, evaluate)
    np.testing.assert_array_equal(lab, disc)
    assert rounds == len(calls) and sum(calls) + 25 == evaluated.sum() < disc.size / 2


def test_bad_slices_are_refused(refined):
    from sweep.config import ConfigError

    work, _, store, _ = refined
    r = sweep_cli("refine", store, "--x", "E0", "--y", "i0", cwd=work)
    assert r.returncode == 2 and "pick one with --sel P0=VALUE" in r.stderr
    assert r.stderr.strip().count("\n") == 0
    cases = [
        (("E0", "Delta0", ["P0=0"], 3), "'Delta0' has one value"),
        (("E0", "E0", [], 3), "both 'E0'"),
        (("E0", "nope", [], 3), "unknown dimension"),
        (("E0", "i0", ["P0=0"], 0), "--levels = 0"),
        (("E0", "i0", ["P0=5"], 3), "outside the store's range"),
    ]
    for (x, y, sel, levels), msg in cases:
        with pytest.raises(ConfigError, match=re.escape(msg)):
            run_refine(store, x, y, sel=sel, levels=levels)
