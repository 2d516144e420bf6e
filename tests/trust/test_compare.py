"""`sweep compare` on the Fig. 13 closed-loop region (configs/fig13_region.toml): the full and
the averaged model on the same grid, their agreement away from basin boundaries, and a
summary that names where they disagree; the store resumes and `sweep status` reads it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep.config import load_config
from sweep.engine.batch import evaluate_points
from sweep.store import Grid
from sweep.trust.annotations import boundary_of
from sweep.trust.compare import run_compare, summary
from tests._cli import CONFIGS
from tests._cli import sweep as sweep_cli
from tests._contract import Case, StoreContract

REGION = CONFIGS / "fig13_region.toml"


@pytest.fixture(scope="module")
def compared(tmp_path_factory) -> tuple[Path, Path, str]:
    work = tmp_path_factory.mktemp("compare")
    r = sweep_cli("compare", REGION, "-o", work / "f13.zarr", "-q", cwd=work, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return work, work / "f13.zarr", r.stdout


def test_models_agree_away_from_boundaries_and_the_summary_names_the_rest(compared):
    _, store, out = compared
    ds = xr.open_zarr(store).load()
    sf, sa = ds["success_full"].values, ds["success_averaged"].values
    assert ds["done"].values.all()
    np.testing.assert_array_equal(ds["disagree"].values, sf != sa)
    dims = list(ds["success_full"].dims)
    coords = {d: ds[d].values for d in dims}
    interior = ~boundary_of(sf, dims, coords)
    # measured on this region: 97.0 % in interior cells (572 of 600 points), 95.0 % overall;
    # the averaged model fails where the full one localizes from near-antiphase states at
    # i0 = 0.35 A and E0 >= 25 (Fig. 13a's mode), and almost nowhere at i0 = 0.5 A
    agree_interior = np.mean((sf == sa)[interior])
    assert agree_interior >= 0.96, agree_interior
    assert interior.mean() > 0.9
    assert dims == ["E0", "P0", "Delta0", "i0"]  # the feedback law's one gain
    i0 = list(coords["i0"])
    dis = sf != sa
    assert dis[..., i0.index(0.35)].mean() > 5 * dis[..., i0.index(0.5)].mean()
    # the report says so: rates by region and the slices and ranges where they disagree
    assert "in interior cells" in out and "in boundary cells" in out
    assert "by E0:" in out and "by i0:" in out
    lines = out.splitlines()
    k = lines.index(next(x for x in lines if x.startswith("where they disagree most")))
    worst = lines[k + 1]
    assert "i0 = 0.35" in worst and "Delta0" in worst and "E0" in worst
    d = coords["Delta0"][np.nonzero(dis[..., i0.index(0.35)])[2]]
    assert f"Delta0 {d.min():.4g}..{d.max():.4g}" in worst
    # t_reach of the two models where both reach: the averaged model within a fraction of
    # a second (the envelope step is 0.1 s)
    both = np.isfinite(ds["t_reach_diff"].values)
    assert both.mean() > 0.9
    assert np.median(np.abs(ds["t_reach_diff"].values[both])) < 0.1


def test_the_store_records_the_full_command_line(compared):
    """As `sweep run`'s: the command line with its -o in history and command_line, the
    command that resumes it (without -o) in run_command."""
    _, store, _ = compared
    attrs = xr.open_zarr(store).attrs
    want = f"sweep compare {REGION} -o f13.zarr -q"
    assert attrs["command_line"] == want, attrs["command_line"]
    assert want in attrs["history"]
    assert attrs["run_command"] == f"sweep compare {REGION}"


def test_values_are_each_models_own(compared):
    _, store, _ = compared
    cfg = load_config(REGION)
    ds = xr.open_zarr(store)
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    pick = np.arange(0, mesh[0].size, 37)
    pts = {k: m.reshape(-1)[pick] for k, m in zip(coords, mesh, strict=True)}
    for kind in ("full", "averaged"):
        m = evaluate_points(cfg.with_model(kind), pts)
        np.testing.assert_array_equal(ds[f"success_{kind}"].values.reshape(-1)[pick], m["success"])
        np.testing.assert_array_equal(ds[f"t_reach_{kind}"].values.reshape(-1)[pick], m["t_reach"])


def test_resume_status_and_refusals(compared):
    work, store, _ = compared
    cfg = load_config(REGION)
    report = run_compare(cfg, store, quiet=True)
    assert report.chunks_computed == 0
    r = sweep_cli("status", store, cwd=work)
    assert r.returncode == 0 and r.stdout == summary(store)
    # a sweep of the same config may not take the comparison store, nor it a sweep store
    r = sweep_cli("run", REGION, "-o", store, cwd=work)
    assert r.returncode == 2 and "variables" in r.stderr
    r = sweep_cli("compare", REGION, "--set", "control.i0=0.4", "-o", store, cwd=work)
    assert r.returncode == 2 and "--overwrite" in r.stderr


class TestCompareContract(StoreContract):
    """The store contract (tests/_contract.py) for `sweep compare`."""

    @pytest.fixture
    def case(self, compared) -> Case:
        work, store, _ = compared
        n = Grid.from_config(load_config(REGION)).n_chunks
        return Case(work, ("compare", str(REGION)), store, n, damaged="t_reach_full")


def test_limits_apply_to_a_comparison_and_nothing_is_written(compared):
    """`sweep compare` runs through the engine's checks: a grid beyond limits.confirm_points
    needs --yes; an averaged config whose full model would take more than limits.max_steps
    steps is refused (the comparison integrates the full model too); exit 2, one line."""
    work, _, _ = compared
    big = work / "big.zarr"
    r = sweep_cli("compare", REGION, "--set", "limits.confirm_points=100", "-o", big, cwd=work)
    assert r.returncode == 2 and "pass --yes" in r.stderr and not big.exists(), r.stderr
    assert r.stderr.strip().count("\n") == 0
    fine = ["--set", "model.kind='averaged'", "--set", "integrator.dt=1e-6"]
    r = sweep_cli("compare", REGION, *fine, "-o", big, cwd=work)
    assert r.returncode == 2 and not big.exists(), r.stderr
    assert "integrator.dt" in r.stderr and "limits.max_steps" in r.stderr, r.stderr
