"""The gains belong to the law: a sweep's dimensions are the initial state and the chosen
law's gains, and the views take the gains and the free system from the law's record.

An open-loop grid over (A, B) gets `sweep status`'s gain table and `sweep plot`'s free vs
controlled view, as the feedback laws' (i0, eta) grids do; a store written by an earlier
version, whose dimensions were always E0, P0, Delta0, i0, eta, keeps resuming.
"""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from sweep.config import LEGACY_CORE_DIMS, config_from_dict, core_dims
from sweep.engine.execute import run_sweep
from sweep.engine.status import status_text
from sweep.store import Grid, create_store, open_store
from sweep.views.cost import cost_table
from sweep.views.maps import basin_map, compare_maps, free_gains

OPEN_LOOP = {
    "control": {"law": "open_loop", "coils": "first", "tk": 4.0},
    "integrator": {"dt": 2e-3, "t_end": 2.0},
    "grid": {
        "E0": [10.0, 20.0],
        "P0": [0.5],
        "Delta0": [0.0, 1.5],
        "A": [0.0, 0.1],
        "B": [0.0, 0.2],
    },
    "run": {"chunk_points": 4},
}

FEEDBACK = {
    "control": {"law": "feedback"},
    "integrator": {"dt": 2e-3, "t_end": 2.0},
    "grid": {"E0": [10.0, 30.0], "P0": [-0.5, 0.5], "Delta0": [0.5, 2.5], "i0": [0.0, 0.35]},
    "run": {"chunk_points": 4},
}


@pytest.fixture(scope="module")
def open_loop(client, tmp_path_factory):
    cfg = config_from_dict(OPEN_LOOP)
    store = tmp_path_factory.mktemp("gains") / "ol.zarr"
    run_sweep(cfg, store, quiet=True, name="ol", client=client)
    return cfg, store


def test_the_dimensions_are_the_state_then_the_laws_gains():
    assert core_dims("open_loop") == ("E0", "P0", "Delta0", "A", "B", "tk")
    assert core_dims("feedback") == ("E0", "P0", "Delta0", "i0")
    assert core_dims("feedback_decay") == ("E0", "P0", "Delta0", "i0", "eta")
    assert core_dims("none") == ("E0", "P0", "Delta0")
    cfg = config_from_dict(OPEN_LOOP)
    assert tuple(cfg.grid_coords()) == ("E0", "P0", "Delta0", "A", "B", "tk")
    assert cfg.grid_coords()["tk"].tolist() == [4.0]  # not in the grid: its [control] value


def test_an_open_loop_grid_gets_the_gain_table(open_loop):
    _, store = open_loop
    ds = xr.open_zarr(store)
    assert tuple(ds.dims) == ("E0", "P0", "Delta0", "A", "B", "tk")
    text = status_text(store)
    lines = text.splitlines()
    k = lines.index("success by (A, B), % of done points:")
    assert lines[k + 1].split() == ["A", "(A)", "\\", "B", "0", "0.2"]
    for row, a in zip(lines[k + 2 : k + 4], (0.0, 0.1), strict=True):
        want = [100 * float(ds.success.sel(A=a, B=b).mean()) for b in (0.0, 0.2)]
        assert [float(x) for x in row.split()[1:]] == pytest.approx(want, abs=0.06)
    assert "i0" not in text.split("grid")[1].split("\n")[0]


def test_an_open_loop_grid_gets_the_free_vs_controlled_view(open_loop):
    _, store = open_loop
    ds = open_store(store)
    assert free_gains(ds) == {"A": 0.0, "B": 0.0}
    free, ctrl = compare_maps(ds, x="E0", y="Delta0")
    assert free.label == "free system (A = 0 A, B = 0 A)"
    assert ctrl.label.startswith("controlled (mean over the settings of A, B but")
    # the free map is the (A, B) = (0, 0) slice; no current flows there
    np.testing.assert_array_equal(
        free.data.values, basin_map(ds, x="E0", y="Delta0", sel=["A=0", "B=0"]).data.values
    )
    assert float(ds.i_peak.sel(A=0.0, B=0.0).max()) == 0.0
    # the controlled map is the mean over the three other settings, not over all four
    others = [(0.0, 0.2), (0.1, 0.0), (0.1, 0.2)]
    want = np.mean(
        [ds.success.sel(A=a, B=b).squeeze(drop=True).transpose("Delta0", "E0").values
         for a, b in others], axis=0,
    )  # fmt: skip
    np.testing.assert_allclose(ctrl.data.values, want)
    assert ctrl.n_missing == 0
    table = cost_table(ds)
    assert set(table.success_rate.dims) == {"A", "B"}


def test_a_store_of_the_earlier_dimensions_keeps_resuming(client, tmp_path):
    """A store laid out with the dimensions every earlier version wrote (E0, P0, Delta0, i0,
    eta) for a law that reads no eta resumes along them, and holds what a store of today's
    layout holds."""
    cfg = config_from_dict(FEEDBACK)
    coords = cfg.grid_coords(core=LEGACY_CORE_DIMS)
    assert tuple(coords) == ("E0", "P0", "Delta0", "i0", "eta")
    legacy = tmp_path / "legacy.zarr"
    legacy.mkdir()
    create_store(legacy, cfg, Grid(coords, (1, 2, 2, 2, 1)), "legacy")  # as a killed run left it
    report = run_sweep(cfg, legacy, quiet=True, name="legacy", client=client)
    assert report.chunks_computed == 2
    now = tmp_path / "now.zarr"
    run_sweep(cfg, now, quiet=True, name="now", client=client)
    old, new = xr.open_zarr(legacy), xr.open_zarr(now)
    assert tuple(old.dims) == LEGACY_CORE_DIMS and tuple(new.dims) == core_dims("feedback")
    for v in new.data_vars:
        np.testing.assert_array_equal(old[v].squeeze("eta", drop=True).values, new[v].values, v)
    again = run_sweep(cfg, legacy, quiet=True, name="legacy", client=client)
    assert again.chunks_computed == 0  # complete: nothing to do
    assert "success by (i0)" in status_text(legacy)
